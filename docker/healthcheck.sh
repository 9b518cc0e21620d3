#!/bin/sh
# Docker HEALTHCHECK for a zform container: exit 0 iff the liveliness token of this container's
# own process (role ZFORM_ROLE, id ZFORM_ID, swarm ZFORM_SWARM) is visible on Zenoh.
#
# The probe connects only to the process in this container (its listen endpoint on loopback)
# and must not listen itself: it would collide with the process's own port (ZFORM_LISTEN and
# ZFORM_ENDPOINT are dropped).
set -eu
role="${ZFORM_ROLE:-agent}"
id="${ZFORM_ID:-0}"
connect="${ZFORM_HEALTH_CONNECT:-tcp/127.0.0.1:7447}"
set -- --role "$role" --id "$id"
if [ -n "${ZFORM_SWARM:-}" ]; then
    set -- --swarm "$ZFORM_SWARM" "$@"
fi
exec env -u ZFORM_LISTEN -u ZFORM_ENDPOINT ZFORM_CONNECT="$connect" zform health "$@"
