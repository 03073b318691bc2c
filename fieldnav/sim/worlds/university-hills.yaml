# Simulated world of University Hills (Irvine): the mapping that goes under the site file's `sim:`.
# Local east/north metres about the datum = waypoint cell (0, 0); the 6 x 6 grid at 8.3 m spans
# (0, 0)..(41.5, 41.5), unrotated. Format: fieldnav/sim/world.py (parse_world).
#
# Calibrated against the paper (issue 14; README "The simulator" gives the evidence):
# - "primarily scrub brush, dirt, hills and a dirt road along the North side": dirt and the road
#   roll at 0.095 / 0.09 A, so that the cheapest routes cost what Table II's learned 25th
#   percentile says (4.67 over 4 segments, 1.17 a segment: c_avg = 0.108 A with the hills).
# - "High current cost ... in the Southeast ... scrub brush, which the robot struggled to
#   traverse over and often got stuck on": a block of brush (slow, 0.30 A: about 7-9 a segment)
#   in the middle of the south-east with impassable clumps, two of them over the waypoints (1,4)
#   and (2,3): the robot pushes against the scrub 2.3 m short of the waypoint with the wheels
#   straining (stall current) until the 45 s timeout, then backs out (drive back). Inside the
#   grid, not in its corner, as Table II needs both a low learned 75th percentile (9.06) and a
#   huge naive one (49.5): 3 % of the analysed pairs end on one of these two cells, 34 % of the
#   naive routes cross one. (A slow thicket instead trapped the robot: turning in place is
#   slowed too, so it could not turn round to drive back within the timeout.)
# - "Small patches of tall grass ... detected as obstacles, but ... traversed": tall grass in the
#   north-west (LiDAR-visible, slow 0.85, 0.11 A).
surfaces:
  dirt:       {current_a: 0.095, current_noise_a: 0.03, traversability: free, lidar_height_m: 0.05, color: "#cdb083"}
  road:       {current_a: 0.09, current_noise_a: 0.015, traversability: free, lidar_height_m: 0.0, color: "#e2d3ac"}
  tall_grass: {current_a: 0.11, current_noise_a: 0.02, traversability: slow, speed_factor: 0.85, lidar_height_m: 0.7, color: "#c9d36a"}
  brush:      {current_a: 0.30, current_noise_a: 0.08, traversability: slow, speed_factor: 0.45, lidar_height_m: 0.6, color: "#8a9a4b"}
  scrub:      {current_a: 0.6, current_noise_a: 0.1, traversability: impassable, lidar_height_m: 1.3, color: "#4d6a2c"}
default_surface: dirt
regions:
  # scrub brush over the middle of the south-east (cols 3-4, rows 1-2, and their edges)
  - {type: polygon, surface: brush,
     points: [[21.5, 4], [30, 1], [38, 2.5], [40, 10], [37.5, 19.5], [30, 20.5], [23, 19.5], [21, 12]]}
  # impassable clumps over two waypoints: the robot gets stuck on them
  - {type: circle, surface: scrub, x: 33.2, y: 8.3, radius: 2.0}
  - {type: circle, surface: scrub, x: 24.9, y: 16.6, radius: 2.0}
  # impassable clumps between the waypoints
  - {type: circle, surface: scrub, x: 29.3, y: 12.5, radius: 1.5}
  - {type: circle, surface: scrub, x: 29.0, y: 4.0, radius: 1.4}
  - {type: circle, surface: scrub, x: 37.0, y: 13.4, radius: 1.3}
  # tall grass in the north-west (cols 0-2, rows 2-4)
  - {type: circle, surface: tall_grass, x: 12.5, y: 20.8, radius: 2.5}
  - {type: circle, surface: tall_grass, x: 20.8, y: 29.0, radius: 2.5}
  - {type: circle, surface: tall_grass, x: 4.2, y: 12.5, radius: 2.2}
  - {type: polygon, surface: tall_grass, points: [[-8, 21], [2.5, 20.0], [7.5, 23.5], [5.5, 28.0], [-8, 28.5]]}
  - {type: circle, surface: tall_grass, x: 8.6, y: 31.2, radius: 4.2}
  - {type: circle, surface: tall_grass, x: 16.2, y: 25.6, radius: 3.0}
  - {type: circle, surface: tall_grass, x: 1.5, y: 35.0, radius: 3.0}
  - {type: circle, surface: tall_grass, x: 17.4, y: 34.6, radius: 2.4}
  # dirt road along the north side (row 5)
  - {type: road, surface: road, width: 4.5,
     points: [[-16, 43.4], [0, 41.9], [12, 42.4], [24, 42.9], [36, 41.3], [58, 42.4]]}
relief:
  hills:
    - {x: 6,  y: 6,  sigma: 9.0, height: 2.2}
    - {x: 38, y: 32, sigma: 8.0, height: 1.6}
    - {x: 22, y: 18, sigma: 5.0, height: -0.7}
    - {x: 28, y: 44, sigma: 14.0, height: -1.0}      # the road runs along a shallow valley
