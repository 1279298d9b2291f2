"""panelnav bridge: the bus (typed messages over Zenoh) and the MAVLink adapter.

Not built yet: issue 4 (bus) and issue 5 (MAVLink) fill this package.
"""
