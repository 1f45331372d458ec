#!/bin/sh
# Run a command inside a loopback-only network namespace, so that Ray (which otherwise binds and
# dials the host's outward address, and probes 8.8.8.8 at start-up) can only use 127.0.0.1.
# Where no namespace can be made (not root, no user namespaces), the command still runs with
# CHIMERA_NETNS_UNAVAILABLE set to the reason: the Ray tests then skip and say why.
# Usage: tests/ray_netns.sh python -m pytest -q tests/test_batch_ray.py
if [ -n "$CHIMERA_IN_NETNS" ]; then exec "$@"; fi
if unshare -n true 2>/dev/null; then
    exec unshare -n sh -c 'ip link set lo up && CHIMERA_IN_NETNS=1 exec "$@"' sh "$@"
elif unshare -rn true 2>/dev/null; then
    exec unshare -rn sh -c 'ip link set lo up && CHIMERA_IN_NETNS=1 exec "$@"' sh "$@"
fi
CHIMERA_NETNS_UNAVAILABLE="unshare -n failed (needs root or unprivileged user namespaces)" \
    exec "$@"
