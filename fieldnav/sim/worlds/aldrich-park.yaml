# Simulated world of Aldrich Park (UC Irvine): the mapping that goes under the site file's `sim:`.
# Local east/north metres about the datum = waypoint cell (0, 0); the 7 x 7 grid at 4.7 m spans
# (0, 0)..(28.2, 28.2), unrotated. Format: fieldnav/sim/world.py (parse_world).
# Mostly grass and a paved road (similar current), a rutted dirt road along column 4 with
# rain-cut crevasses (high current, brief ground returns on the LiDAR), trees near several
# waypoints, occasional foot traffic.
surfaces:
  grass:    {current_a: 0.115, current_noise_a: 0.02, traversability: free, lidar_height_m: 0.08, color: "#7fb55a"}
  pavement: {current_a: 0.105, current_noise_a: 0.012, traversability: free, lidar_height_m: 0.0, color: "#b4b4b4"}
  dirt:     {current_a: 0.20, current_noise_a: 0.05, traversability: slow, speed_factor: 0.9, lidar_height_m: 0.0, color: "#b98b5a"}
  hedge:    {current_a: 0.5, current_noise_a: 0.05, traversability: impassable, lidar_height_m: 1.2, color: "#3f6b2f"}
default_surface: grass
regions:
  # paved road across the north of the grid (row 5), curving like the park's ring path
  - {type: road, surface: pavement, width: 3.2,
     points: [[-14, 19.5], [-2, 21.5], [7, 23.2], [14, 24.0], [22, 23.0], [30, 21.0], [42, 18.5]]}
  # paved path from the south-west entrance joining the road
  - {type: road, surface: pavement, width: 2.0,
     points: [[-12, -6], [-3, 1.5], [2.5, 9.0], [4.0, 16.0], [3.0, 22.0]]}
  # dirt service road along column 4 (x = 18.8), from the south edge up to the paved road
  - {type: road, surface: dirt, width: 3.2,
     points: [[20.5, -14], [19.3, -2], [18.6, 6], [19.1, 13], [18.5, 19], [17.8, 23.2]]}
  # a clipped hedge by the south-east corner (impassable, well clear of the waypoints)
  - {type: road, surface: hedge, width: 1.0, points: [[31.5, -4], [31.5, 3.5]]}
obstacles:
  trees:
    - {x: 6.4,  y: 5.9,  radius: 0.35, height: 9}    # by (1,1)
    - {x: 9.6,  y: 1.9,  radius: 0.30, height: 7}    # by (0,2)
    - {x: 11.7, y: 15.6, radius: 0.45, height: 12}   # between (3,2) and (3,3)
    - {x: 1.6,  y: 13.3, radius: 0.30, height: 8}    # by (3,0)
    - {x: 20.7, y: 15.1, radius: 0.35, height: 10}   # road edge by (3,4)
    - {x: 25.4, y: 12.6, radius: 0.50, height: 14}   # by (3,5)
    - {x: 15.9, y: 20.9, radius: 0.40, height: 11}   # by (4,3), near the junction
    - {x: 9.0,  y: 26.4, radius: 0.35, height: 9}    # by (6,2)
    - {x: 22.0, y: 27.6, radius: 0.40, height: 10}   # by (6,5)
    - {x: 28.0, y: 6.6,  radius: 0.30, height: 6}    # by (1,6)
    - {x: 14.6, y: 10.9, radius: 0.30, height: 7}    # by (2,3)
relief:
  hills:
    - {x: 5,  y: 11, sigma: 7.0, height: 1.2}        # the knoll in the west
    - {x: 27, y: 3,  sigma: 6.0, height: 1.0}
    - {x: 12, y: 30, sigma: 6.0, height: -0.8}       # a hollow north of the road
    - {x: 20, y: 26, sigma: 12.0, height: 0.9}       # the dirt road climbs to the paved one
  hollows:
    # washed-out holes at (1,4), (2,4) and (3,4): the floor is wider than the 1 m arrival
    # radius, so a segment into the cell ends after the drop and one out starts with the climb
    - {x: 18.9, y: 4.6, radius: 1.5, depth: 0.2, wall: 0.5}
    - {x: 18.7, y: 9.5, radius: 1.4, depth: 0.22, wall: 0.5}
    - {x: 18.9, y: 14.2, radius: 1.5, depth: 0.2, wall: 0.45}
  crevasses:
    # rain-cut ruts across and along the dirt road between the holes
    - {points: [[17.3, 2.0], [20.3, 1.6]], depth: 0.12, width: 1.0}
    - {points: [[17.4, 7.2], [20.3, 6.8]], depth: 0.13, width: 1.0}
    - {points: [[17.5, 11.8], [20.4, 12.2]], depth: 0.12, width: 1.0}
    - {points: [[17.6, 16.8], [20.3, 17.2]], depth: 0.13, width: 1.0}
    - {points: [[17.8, -1.6], [20.6, -1.0]], depth: 0.12, width: 1.0}
    - {points: [[19.8, 18.6], [19.3, 21.0]], depth: 0.10, width: 0.8}
pedestrians:
  # occasional walkers on the paved road and across the lawn
  - {path: [[-6, 20.8], [7, 23.2], [14, 24.0], [22, 23.0], [34, 20.2]], speed_mps: 1.3,
     mode: bounce, every_s: 150, visible_s: 40}
  - {path: [[-3, 1], [14, 12], [30, 18]], speed_mps: 1.1, radius: 0.25, every_s: 420,
     visible_s: 32, offset_s: 200}
