# Simulated world of University Hills (Irvine): the mapping that goes under the site file's `sim:`.
# Local east/north metres about the datum = waypoint cell (0, 0); the 6 x 6 grid at 8.3 m spans
# (0, 0)..(41.5, 41.5), unrotated. Format: fieldnav/sim/world.py (parse_world).
# Dirt and hills, a dirt road along the north side, scrub brush dense in the south-east (slow,
# high current, clumps that stop the robot; all seen by the LiDAR) and patches of tall grass in
# the north-west (seen by the LiDAR as obstacles, easy to drive through).
surfaces:
  dirt:       {current_a: 0.14, current_noise_a: 0.03, traversability: free, lidar_height_m: 0.05, color: "#cdb083"}
  road:       {current_a: 0.12, current_noise_a: 0.015, traversability: free, lidar_height_m: 0.0, color: "#e2d3ac"}
  tall_grass: {current_a: 0.135, current_noise_a: 0.02, traversability: slow, speed_factor: 0.85, lidar_height_m: 0.7, color: "#c9d36a"}
  brush:      {current_a: 0.42, current_noise_a: 0.08, traversability: slow, speed_factor: 0.45, lidar_height_m: 0.6, color: "#8a9a4b"}
  scrub:      {current_a: 0.6, current_noise_a: 0.1, traversability: impassable, lidar_height_m: 1.3, color: "#4d6a2c"}
default_surface: dirt
regions:
  # scrub brush over the south-east quarter (cols 3-5, rows 0-2, and (3,5))
  - {type: polygon, surface: brush,
     points: [[19.0, -14], [58, -14], [58, 24], [46, 28.5], [38, 25.5], [30.5, 23.0], [23.0, 19.5], [19.5, 11.0], [16.5, 2.0]]}
  # dense clumps that the robot gets stuck on, between the waypoints
  - {type: circle, surface: scrub, x: 29.0, y: 4.2,  radius: 2.5}
  - {type: circle, surface: scrub, x: 37.4, y: 12.4, radius: 2.5}
  - {type: circle, surface: scrub, x: 37.2, y: -0.4, radius: 1.8}
  - {type: circle, surface: scrub, x: 45.2, y: 5.0,  radius: 2.4}
  - {type: circle, surface: scrub, x: 29.6, y: 13.0, radius: 1.7}
  - {type: circle, surface: scrub, x: 33.4, y: 21.0, radius: 1.6}
  - {type: circle, surface: scrub, x: 44.5, y: 20.0, radius: 2.2}
  - {type: circle, surface: scrub, x: 21.2, y: 6.8,  radius: 1.4}
  - {type: road,   surface: scrub, width: 2.4, points: [[36, -10], [48, -6], [56, 2]]}
  # tall grass in the north-west (cols 0-2, rows 3-4)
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
