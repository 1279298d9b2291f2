# Paper Sec. 4.1, second obstacle set: three 300 m obstacles; two run roughly
# parallel to the track and the third lies across them, overlapping both, so
# the way to the goal is blocked: climb over or go round (paper Figs. 15-16).
name: paper-2
description: blocked corridor, 300 m walls (paper Figs. 15-16)
home: {lat_deg: 39.0917, lon_deg: -8.9606, alt_m: 40.0}
start: {position_m: [0.0, 0.0, 180.0], heading_deg: 180.0, airspeed_mps: 22.0}
goals:
  - [0.0, -2000.0, 150.0]
obstacles:
  - {center: [-250.0, -900.0], size: [700.0, 60.0], height: 300.0, yaw_deg: 91.0}
  - {center: [270.0, -900.0], size: [700.0, 60.0], height: 300.0, yaw_deg: 87.0}
  - {center: [10.0, -1280.0], size: [600.0, 60.0], height: 300.0, yaw_deg: 2.0}
aircraft: antex-x02
map: {cell_m: 10.0}     # finer than the paper's 20 m: measured to keep boxes whole (README)
planner: {U: 900.0, alpha: 100.0, safety_ratio: 0.9, subdivide: [1, 1]}
