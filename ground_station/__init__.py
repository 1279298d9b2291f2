"""panelnav ground_station: relay between planner and autopilot with pilot override.

Not built yet: issue 4 fills this package.
"""
