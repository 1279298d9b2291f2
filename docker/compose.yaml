# The chain in containers. Default: the vehicle hosts the bus (a Zenoh router on the container's
# port 7447, published on the host's 127.0.0.1:7447 only), the others are its clients.
#   docker compose -f docker/compose.yaml up --build
#   panelnav gs status --connect tcp/127.0.0.1:7447        # from the host
# Through a Zenoh router of its own instead (`panelnav router`, published on 127.0.0.1:7448; every
# process of the chain, the vehicle too, is its client): docker/router.env turns it on.
#   docker compose -f docker/compose.yaml --env-file docker/router.env up --build
#   panelnav gs status --connect tcp/127.0.0.1:7448
# An external autopilot (ArduPilot/PX4 SITL or hardware) instead of the simulated vehicle: the
# MAVLink bridge takes the vehicle's place on the bus (and its name), the simulated range finder
# scans the scenario's obstacles from the bridge's state:
#   COMPOSE_PROFILES=mavlink PANELNAV_AUTOPILOT=udpin:0.0.0.0:14550 docker compose -f docker/compose.yaml up
# (COMPOSE_PROFILES=sim, the simulated vehicle, is the default: docker/.env.)
# Endpoints, scenario, speed-up, image and host ports come from the environment (defaults below);
# PANELNAV_BASE_IMAGE is the Dockerfile's BASE_IMAGE (docker/make-base-image.sh makes one from
# Debian's packages where Docker Hub is not reachable).
name: panelnav

x-panelnav: &panelnav
  image: ${PANELNAV_IMAGE:-panelnav:latest}
  environment:
    PYTHONUNBUFFERED: "1"

services:
  vehicle:
    <<: *panelnav
    profiles: [sim]
    command: ["vehicle", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}", "--speedup", "${PANELNAV_SPEEDUP:-1}",
              "--listen", "${PANELNAV_VEHICLE_LISTEN-tcp/0.0.0.0:7447}",
              "--connect", "${PANELNAV_VEHICLE_CONNECT:-}", "--mode", "${PANELNAV_MODE:-auto}"]
    depends_on:
      router: {condition: service_started, required: false}
    ports:
      - "127.0.0.1:${PANELNAV_HOST_PORT:-7447}:7447"

  planner:
    <<: *panelnav
    build:  # the one image of every service, built once: here, as the planner runs in every profile
      context: ..
      dockerfile: docker/Dockerfile
      args:
        BASE_IMAGE: ${PANELNAV_BASE_IMAGE:-python:3.11-slim}
    command: ["planner", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}", "--connect", "${PANELNAV_CONNECT:-tcp/vehicle:7447}",
              "--mode", "${PANELNAV_MODE:-auto}"]
    depends_on: &bus-host
      vehicle: {condition: service_started, required: false}
      bridge: {condition: service_started, required: false}

  gs:
    <<: *panelnav
    command: ["gs", "--scenario", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}", "--connect", "${PANELNAV_CONNECT:-tcp/vehicle:7447}",
              "--mode", "${PANELNAV_MODE:-auto}"]
    depends_on: *bus-host

  bridge:
    <<: *panelnav
    profiles: [mavlink]
    command: ["bridge", "--autopilot", "${PANELNAV_AUTOPILOT:-udpin:0.0.0.0:14550}",
              "--scenario", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--home=${PANELNAV_HOME:-}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}",
              "--listen", "${PANELNAV_VEHICLE_LISTEN-tcp/0.0.0.0:7447}",
              "--connect", "${PANELNAV_VEHICLE_CONNECT:-}", "--mode", "${PANELNAV_MODE:-auto}"]
    networks:
      default:
        aliases: [vehicle]  # the bus host keeps its name: planner and gs connect unchanged
    ports:
      - "127.0.0.1:${PANELNAV_HOST_PORT:-7447}:7447"
      - "127.0.0.1:14550:14550/udp"  # the autopilot (or MAVProxy --out) sends here (loopback; widen it for a radio on another host); for serial add `devices:`

  sensor:
    <<: *panelnav
    profiles: [mavlink]
    command: ["sensor", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}", "--connect", "${PANELNAV_CONNECT:-tcp/vehicle:7447}",
              "--mode", "${PANELNAV_MODE:-auto}"]
    depends_on: *bus-host

  router:
    <<: *panelnav
    profiles: [router]
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "127.0.0.1:${PANELNAV_ROUTER_HOST_PORT:-7448}:7447"
