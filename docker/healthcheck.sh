#!/bin/sh
# Docker HEALTHCHECK for a zform container.
#
# Default (ZFORM_HEALTH_FILE set, as in the image): healthy iff this container's process has
# touched its heartbeat file within ZFORM_HEALTH_MAX_AGE seconds. The process writes it only
# while it is healthy on Zenoh (zform.runtime.health: the world's loop runs; an agent's loop
# runs and it sees the world's liveliness token through the router). No Python starts here:
# a probe process per interval in every container stalls the flying processes on small hosts.
#
# ZFORM_HEALTH_PROBE=1: the external probe instead (`zform health`: a Zenoh session asks for
# this process's own liveliness token; costs a Python start per interval).
set -eu
if [ -n "${ZFORM_HEALTH_FILE:-}" ] && [ "${ZFORM_HEALTH_PROBE:-0}" != "1" ]; then
    [ -f "$ZFORM_HEALTH_FILE" ] || exit 1
    age=$(( $(date +%s) - $(stat -c %Y "$ZFORM_HEALTH_FILE") ))
    [ "$age" -le "${ZFORM_HEALTH_MAX_AGE:-5}" ] || exit 1
    exit 0
fi
role="${ZFORM_ROLE:-agent}"
id="${ZFORM_ID:-0}"
connect="${ZFORM_HEALTH_CONNECT:-tcp/127.0.0.1:7447}"
set -- --role "$role" --id "$id"
if [ -n "${ZFORM_SWARM:-}" ]; then
    set -- --swarm "$ZFORM_SWARM" "$@"
fi
exec env -u ZFORM_LISTEN -u ZFORM_ENDPOINT ZFORM_CONNECT="$connect" zform health "$@"
