# Simulated world of Aldrich Park (UC Irvine): the mapping that goes under the site file's `sim:`.
# Local east/north metres about the datum = waypoint cell (0, 0); the 7 x 7 grid at 4.7 m spans
# (0, 0)..(28.2, 28.2), unrotated. Format: fieldnav/sim/world.py (parse_world).
#
# Calibrated against the paper (issue 14; README "The simulator" gives the evidence):
# - "similar weight values between the grass and roads": grass and pavement roll at about the
#   same current; Table I's learned median (5.90 over 5 segments, 1.18 a segment) puts a typical
#   segment at c_avg = 0.109 A, slopes, steering and noise included, so the rolling currents are
#   0.08 / 0.075 A and the knolls gentle (at most a 4 % grade).
# - "the uneven dirt road produced high current leading to large weights", incoming above
#   outgoing at the crevasses: the dirt road along column 4 with washed-out hollows at (1,4)..(3,4)
#   costs about 3-5 a segment (the real 243-cell checkpoint's largest current weight is 7.3).
# - "a number of trees which serve as obstacles", "high costs mostly in waypoints near trees":
#   22 trunks (0.25-0.5 m), 16 of them 1.3-1.8 m from a waypoint, the rest 2.1-2.5 m; about 25-30 %
#   of segments see an obstacle, as on the real checkpoint (30 % of its driven edges).
# - "foot traffic along the road or occasionally in the grass": walkers on the paved road and
#   across the lawn.

surfaces:
  grass:    {current_a: 0.08, current_noise_a: 0.02, traversability: free, lidar_height_m: 0.08, color: '#7fb55a'}
  pavement: {current_a: 0.075, current_noise_a: 0.012, traversability: free, lidar_height_m: 0.0, color: '#b4b4b4'}
  dirt:     {current_a: 0.12, current_noise_a: 0.05, traversability: slow, speed_factor: 0.9, lidar_height_m: 0.0, color: '#b98b5a'}
  hedge:    {current_a: 0.5, current_noise_a: 0.05, traversability: impassable, lidar_height_m: 1.2, color: '#3f6b2f'}
default_surface: grass
regions:
  # paved road across the north of the grid (row 5), curving like the park's ring path
  - {type: road, surface: pavement, width: 3.2, points: [[-14, 19.5], [-2, 21.5], [7, 23.2], [14, 24.0], [22, 23.0], [30, 21.0], [42, 18.5]]}
  # paved path from the south-west entrance joining the road
  - {type: road, surface: pavement, width: 2.0, points: [[-12, -6], [-3, 1.5], [2.5, 9.0], [4.0, 16.0], [3.0, 22.0]]}
  # dirt service road along column 4 (x = 18.8), from the south edge up to the paved road
  - {type: road, surface: dirt, width: 3.2, points: [[20.5, -14], [19.3, -2], [18.6, 6], [19.1, 13], [18.5, 19], [17.8, 23.2]]}
  # a clipped hedge by the south-east corner (impassable, well clear of the waypoints)
  - {type: road, surface: hedge, width: 1.0, points: [[31.5, -4], [31.5, 3.5]]}
obstacles:
  trees:
    - {x:   5.92, y:  18.25, radius: 0.29, height:  6.7}   # 1.3 m from (4,1)
    - {x:  29.65, y:  -0.46, radius: 0.38, height:  9.2}   # 1.5 m from (0,6)
    - {x:  12.68, y:  28.73, radius: 0.39, height:  8.1}   # 1.5 m from (6,3)
    - {x:  14.13, y:  10.71, radius: 0.26, height: 12.9}   # 1.3 m from (2,3)
    - {x:   9.41, y:  20.30, radius: 0.27, height:  6.5}   # 1.5 m from (4,2)
    - {x:  24.18, y:  12.78, radius: 0.38, height:  6.0}   # 1.5 m from (3,5)
    - {x:  10.60, y:  13.55, radius: 0.26, height: 12.5}   # 1.3 m from (3,2)
    - {x:   9.63, y:   6.22, radius: 0.25, height:  8.1}   # 1.5 m from (1,2)
    - {x:  24.92, y:  18.57, radius: 0.34, height:  8.9}   # 1.4 m from (4,5)
    - {x:   6.04, y:  14.71, radius: 0.30, height: 10.7}   # 1.5 m from (3,1)
    - {x:  24.62, y:   3.88, radius: 0.28, height: 10.7}   # 1.4 m from (1,5)
    - {x:  15.61, y:  18.77, radius: 0.29, height: 13.2}   # 1.5 m from (4,3)
    - {x:   8.10, y:  -0.75, radius: 0.37, height: 10.7}   # 1.5 m from (0,2)
    - {x:   0.43, y:  29.69, radius: 0.34, height: 12.4}   # 1.6 m from (6,0)
    - {x:  12.78, y:  15.98, radius: 0.45, height: 10.8}   # 2.3 m from (3,3)
    - {x:  -1.01, y:  16.02, radius: 0.49, height:  8.3}   # 2.2 m from (3,0)
    - {x:   1.73, y:  14.53, radius: 0.32, height:  8.5}   # 1.8 m from (3,0)
    - {x:  22.85, y:  25.50, radius: 0.47, height:  9.0}   # 2.1 m from (5,5)
    - {x:   5.32, y:  10.96, radius: 0.48, height: 12.2}   # 1.7 m from (2,1)
    - {x:  13.69, y:  21.15, radius: 0.50, height: 10.3}   # 2.4 m from (4,3)
    - {x:   1.87, y:   3.56, radius: 0.37, height: 13.9}   # 2.2 m from (1,0)
    - {x:  12.73, y:   2.57, radius: 0.35, height:  8.3}   # 2.5 m from (1,3)
relief:
  hills:
    - {x: 5, y: 11, sigma: 7.0, height: 0.48}
    - {x: 27, y: 3, sigma: 6.0, height: 0.4}
    - {x: 12, y: 30, sigma: 6.0, height: -0.32}
    - {x: 20, y: 26, sigma: 12.0, height: 0.36}
  hollows:
    # washed-out holes at (1,4), (2,4) and (3,4): the floor is wider than the 1 m arrival
    # radius, so a segment into the cell ends after the drop and one out starts with the climb
    - {x: 18.9, y: 4.6, radius: 1.5, depth: 0.09, wall: 0.5}
    - {x: 18.7, y: 9.5, radius: 1.4, depth: 0.09, wall: 0.5}
    - {x: 18.9, y: 14.2, radius: 1.5, depth: 0.09, wall: 0.45}
  crevasses:
    # rain-cut ruts across and along the dirt road between the holes
    - {points: [[17.3, 2.0], [20.3, 1.6]], depth: 0.12, width: 1.0}
    - {points: [[17.4, 7.2], [20.3, 6.8]], depth: 0.13, width: 1.0}
    - {points: [[17.5, 11.8], [20.4, 12.2]], depth: 0.12, width: 1.0}
    - {points: [[17.6, 16.8], [20.3, 17.2]], depth: 0.13, width: 1.0}
    - {points: [[17.8, -1.6], [20.6, -1.0]], depth: 0.12, width: 1.0}
    - {points: [[19.8, 18.6], [19.3, 21.0]], depth: 0.1, width: 0.8}
pedestrians:
  # walkers on the paved road (both ways) and now and then across the lawn
  - {path: [[-6, 20.8], [7, 23.2], [14, 24.0], [22, 23.0], [34, 20.2]], speed_mps: 1.3, mode: bounce, every_s: 150, visible_s: 40}
  - {path: [[-3, 1], [14, 12], [30, 18]], speed_mps: 1.1, radius: 0.25, every_s: 420, visible_s: 32, offset_s: 200}
  - {path: [[34, 20.2], [22, 23.0], [14, 24.0], [7, 23.2], [-6, 20.8]], speed_mps: 1.1, mode: bounce, every_s: 110, visible_s: 45, offset_s: 60}
  - {path: [[29, -2], [16, 9], [2, 21]], speed_mps: 1.0, radius: 0.25, every_s: 300, visible_s: 35, offset_s: 90}
