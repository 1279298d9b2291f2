"""A watching bus session for chain tests."""

from __future__ import annotations

from bridge.bus import BusConfig, Subscriber, open_session
from bridge.keys import Keys
from bridge.messages import Command, Event, State


class Tap:
    """A session that watches the vehicle's state, the commands and the events."""

    def __init__(self, port: int) -> None:
        self.session = open_session(BusConfig.embedded_connector(port))
        keys = Keys("uav1")
        self.states: list[State] = []
        self.commands: list[Command] = []
        self.events: list[Event] = []
        self.subs = [Subscriber(self.session, keys.state, State, self.states.append),
                     Subscriber(self.session, keys.command, Command, self.commands.append),
                     Subscriber(self.session, keys.events, Event, self.events.append)]

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()
