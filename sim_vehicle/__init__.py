"""panelnav sim_vehicle: fixed-wing dynamics, autopilot emulator and range finder.

Not built yet: issue 3 fills this package.
"""
