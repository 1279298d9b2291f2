# Paper Sec. 4.1, third obstacle set: like the second, but 1,000 m tall and not
# overlapping: a gap between the cross wall and a side wall lets the UAV through
# (paper Figs. 17-18).
name: paper-3
description: corridor with a gap, 1,000 m walls (paper Figs. 17-18)
home: {lat_deg: 39.0917, lon_deg: -8.9606, alt_m: 40.0}
start: {position_m: [0.0, 0.0, 180.0], heading_deg: 180.0, airspeed_mps: 22.0}
goals:
  - [0.0, -2000.0, 150.0]
obstacles:
  - {center: [-250.0, -900.0], size: [700.0, 60.0], height: 1000.0, yaw_deg: 91.0}
  - {center: [380.0, -900.0], size: [700.0, 60.0], height: 1000.0, yaw_deg: 87.0}
  - {center: [-45.0, -1300.0], size: [380.0, 60.0], height: 1000.0, yaw_deg: 0.0}
aircraft: antex-x02
map: {cell_m: 10.0}     # finer than the paper's 20 m: measured to keep boxes whole (README)
planner: {U: 900.0, alpha: 100.0, safety_ratio: 0.9, subdivide: [1, 1]}
