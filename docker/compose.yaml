# The chain in containers. Embedded default: the vehicle listens, the others connect to it.
#   docker compose -f docker/compose.yaml up --build
# Through a Zenoh router instead (processes in client mode, all connecting to it):
#   PANELNAV_MODE=client PANELNAV_CONNECT=tcp/router:7447 PANELNAV_VEHICLE_CONNECT=tcp/router:7447 \
#     docker compose -f docker/compose.yaml --profile router up --build
# Endpoints and scenario come from the environment (defaults below).
name: panelnav

x-panelnav: &panelnav
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: panelnav:latest
  environment:
    PYTHONUNBUFFERED: "1"

services:
  vehicle:
    <<: *panelnav
    command: ["vehicle", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}", "--speedup", "${PANELNAV_SPEEDUP:-1}",
              "--listen", "${PANELNAV_VEHICLE_LISTEN:-tcp/0.0.0.0:7447}",
              "--connect", "${PANELNAV_VEHICLE_CONNECT:-}", "--mode", "${PANELNAV_MODE:-peer}"]
    ports:
      - "127.0.0.1:7447:7447"

  planner:
    <<: *panelnav
    command: ["planner", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}", "--connect", "${PANELNAV_CONNECT:-tcp/vehicle:7447}",
              "--mode", "${PANELNAV_MODE:-peer}"]
    depends_on: [vehicle]

  gs:
    <<: *panelnav
    command: ["gs", "--scenario", "${PANELNAV_SCENARIO:-configs/scenarios/paper-1.yaml}",
              "--vehicle", "${PANELNAV_VEHICLE:-uav1}", "--connect", "${PANELNAV_CONNECT:-tcp/vehicle:7447}",
              "--mode", "${PANELNAV_MODE:-peer}"]
    depends_on: [vehicle]

  router:
    image: eclipse/zenoh:1.10.2
    profiles: [router]
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "127.0.0.1:7448:7447"
