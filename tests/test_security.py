"""The authenticated bus: `panelnav certs` makes a CA and role certificates;
with ``--secure`` every link is mutual TLS and the bus host's access rules
let only the ground station command, only the planner guide, and only the
pilot's CLI take over. The chain still flies."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from bridge.bus import BusConfig, BusOpenError, Publisher, Subscriber, open_session
from bridge.keys import Keys
from bridge.messages import Command, State
from bridge.security import ROLES, make_certificates
from panelnav.chain import ChainProcesses, bus_for, gs_request, run_up
from panelnav.errors import UserError
from tests.conftest import SCENARIOS
from tests.netutil import free_port, wait_for

PAPER_1 = str(SCENARIOS / "paper-1.yaml")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    result = subprocess.run([sys.executable, "-m", "panelnav.cli", "certs", str(d)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    return d


def test_certs_are_signed_by_the_ca_and_name_their_role(certs):
    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    for role in ROLES:
        cert = x509.load_pem_x509_certificate((certs / f"{role}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes,
                               ec.ECDSA(cert.signature_hash_algorithm))
        assert (certs / f"{role}-key.pem").stat().st_mode & 0o077 == 0
    other = make_certificates(certs.parent / "other-ca", roles=("gs",))
    assert other[0].read_bytes() != (certs / "ca.pem").read_bytes()


def test_the_chain_flies_paper_1_with_security_on(certs, tmp_path):
    summary = run_up(PAPER_1, speedup=10.0, out=str(tmp_path / "up"), port=free_port(), status=False,
                     secure=str(certs))
    assert summary["reached_goal"] is True and summary["collisions"] == 0


@pytest.fixture
def secured_chain(certs):
    chain = ChainProcesses(PAPER_1, "uav1", free_port(), speedup=2.0, seed=None, secure=str(certs))
    try:
        chain.start_all(timeout_s=60.0)
        yield chain
    finally:
        chain.stop_all()
        for p in chain.procs.values():
            assert p.poll() is not None


def test_unauthorised_identities_never_command_the_vehicle_or_take_over(secured_chain, certs):
    port = secured_chain.port
    keys = Keys("uav1")
    # the watcher, as the recorder identity
    seen_commands: list[Command] = []
    with open_session(bus_for("recorder", port, secure=str(certs))) as watch:
        sub = Subscriber(watch, keys.command, Command, seen_commands.append, "uav1")
        assert wait_for(lambda: any(c.source == "planner" for c in seen_commands), 60.0), "secured chain never flew"
        # an intruder holding a valid certificate, but the planner's: it may read, it may not command
        states: list[State] = []
        with open_session(bus_for("planner", port, secure=str(certs))) as intruder:
            Subscriber(intruder, keys.state, State, states.append, "uav1")
            assert wait_for(lambda: len(states) > 5, 10.0)  # connected and reading
            pub = Publisher(intruder, keys.command, reliable=True)
            for i in range(20):
                pub.publish(Command(vehicle="uav1", seq=900_000 + i, t=states[-1].t, heading_rad=math.pi / 2,
                                    vrate_mps=3.0, airspeed_mps=30.0, source="pilot"))
                time.sleep(0.05)
            time.sleep(1.0)
            assert not any(c.seq >= 900_000 for c in seen_commands)
            # ... nor take over
            with pytest.raises(UserError, match="no ground station answered"):
                gs_request("takeover", {"heading_deg": 90.0}, "uav1", port, timeout_s=2.0, secure=str(certs),
                           role="planner")
        # a session without any certificate does not even connect
        bare: list[State] = []
        try:
            with open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",)), wait_s=3.0) as plain:
                Subscriber(plain, keys.state, State, bare.append, "uav1")
                time.sleep(2.0)
        except (zenoh.ZError, BusOpenError):
            pass  # refused: as good
        assert bare == []
        # the pilot's CLI identity may take over; the next command is the pilot's
        n = len(seen_commands)
        reply = gs_request("takeover", {"heading_deg": 90.0}, "uav1", port, secure=str(certs))
        assert reply["ok"] is True
        assert wait_for(lambda: any(c.source == "pilot" for c in seen_commands[n:]), 5.0)
        sub.undeclare()
