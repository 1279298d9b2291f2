# Antex-M X02, Portuguese Air Force Academy (paper Tables 1-2, Sec. 4).
# Wingspan, stall and maximum speed are the paper's; the autopilot's lags and
# limits are typical small-UAV values chosen to show the paper's Fig. 14 delays.
name: Antex-M X02
wingspan_m: 2.415
stall_speed_mps: 13.0
max_speed_mps: 41.67          # 150 km/h
cruise_airspeed_mps: 22.0
stall_margin_mps: 3.0         # the autopilot never holds less than stall + margin
max_bank_deg: 30.0            # min turn radius at 22 m/s: 85 m
max_roll_rate_dps: 45.0
bank_time_constant_s: 0.5
heading_gain_per_s: 0.5       # commanded turn rate per radian of heading error
vrate_limit_mps: 3.3          # Piccolo's hard limit (paper Sec. 3.4)
vrate_time_constant_s: 1.5
airspeed_time_constant_s: 3.0
