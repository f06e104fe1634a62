#!/bin/sh
# Container entrypoint: `formation ARGS...`, with the fault settings of the environment
# appended to the commands that take them (world, agent, recorder, run), so that one .env
# file sets the network faults of a whole deployment:
#   FORMATION_LATENCY [s]  FORMATION_JITTER [s]  FORMATION_LOSS [probability]
#   FORMATION_BURST "P_GB,P_BG"  FORMATION_PARTITION SPEC  FORMATION_SEED N
#   FORMATION_DURATION [s]
# An unset or empty variable adds nothing (the scenario's own value holds).
set -eu
case "${1:-}" in
world | agent | recorder | run)
    cmd=$1
    shift
    set -- "$cmd" "$@" \
        ${FORMATION_SEED:+--seed "$FORMATION_SEED"} \
        ${FORMATION_DURATION:+--duration "$FORMATION_DURATION"} \
        ${FORMATION_LATENCY:+--latency "$FORMATION_LATENCY"} \
        ${FORMATION_JITTER:+--jitter "$FORMATION_JITTER"} \
        ${FORMATION_LOSS:+--loss "$FORMATION_LOSS"} \
        ${FORMATION_BURST:+--burst "$FORMATION_BURST"} \
        ${FORMATION_PARTITION:+--partition "$FORMATION_PARTITION"}
    ;;
esac
exec formation "$@"
