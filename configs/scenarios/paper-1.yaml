# Paper Sec. 4.1, first obstacle set: four separated obstacles.
# 1: 500 m tall (too tall to overfly: pass beside); 2: 500 m wide (overfly);
# 3 and 4: 300 m and 250 m tall, 200 m wide. Start level at 180 m heading 180°,
# goal 2,000 m ahead at 150 m. Local ENU metres, origin at home.
name: paper-1
description: four separated obstacles (paper Figs. 11-14)
home: {lat_deg: 39.0917, lon_deg: -8.9606, alt_m: 40.0}
start: {position_m: [0.0, 0.0, 180.0], heading_deg: 180.0, airspeed_mps: 22.0}
goals:
  - [0.0, -2000.0, 150.0]
obstacles:
  - {center: [-70.0, -400.0], size: [160.0, 160.0], height: 500.0, yaw_deg: 10.0}
  - {center: [20.0, -850.0], size: [500.0, 100.0], height: 220.0, yaw_deg: 0.0}
  - {center: [90.0, -1250.0], size: [200.0, 120.0], height: 300.0, yaw_deg: 20.0}
  - {center: [-80.0, -1600.0], size: [200.0, 120.0], height: 250.0, yaw_deg: -15.0}
aircraft: antex-x02
map: {cell_m: 10.0}     # finer than the paper's 20 m: measured to keep boxes whole (README)
wind: {mean_mps: [-3.0, -3.0, 0.0]}   # towards the south-west, 3√2 m/s
turbulence: {w20_mps: 7.7}           # light (15 kt at 20 ft)
planner: {U: 900.0, alpha: 100.0, safety_ratio: 0.9, subdivide: [1, 1]}
