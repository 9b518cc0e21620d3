# Overlay for a swarm spread over two (or more) hosts: the world (the Zenoh router) is
# reachable on the host's port 7447, and the network is no longer internal.
#
# Host A (world + agents 1-2):
#   ZFORM_OUT=$PWD/out docker-compose -f docker/compose.yaml -f docker/compose.expose.yaml \
#     up world agent1 agent2
# Host B (agents 3-4), pointing at host A:
#   ZFORM_CONNECT=tcp/HOST_A_ADDRESS:7447 docker-compose -f docker/compose.yaml \
#     -f docker/compose.expose.yaml up --no-deps agent3 agent4
#
# Not exercised by the test suite (it has one host); the same endpoints work without Docker:
#   host A: zform world square-to-line --router --endpoint tcp/0.0.0.0:7447 --report out/r.json
#   host B: zform agent square-to-line --id 3 --mode client --endpoint tcp/HOST_A_ADDRESS:7447
services:
  world:
    ports:
      - "7447:7447"

networks:
  zform:
    internal: false
