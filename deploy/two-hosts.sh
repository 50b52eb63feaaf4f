#!/usr/bin/env bash
# Two machines on one (issue 11): runs SCENARIO's [[hosts]] "a" (the world's) and "b" in two
# network namespaces joined by a veth pair, 10.77.0.1 and 10.77.0.2, each with its own mount
# namespace and its own tmpfs on /dev/shm and on the run directory, so the two "hosts" share
# no memory and no socket path: only Zenoh over the veth carries data between them.
#
#   deploy/two-hosts.sh SCENARIO [run flags…]
#
# Prints the world host's summary on stdout (`--summary-json PATH` and `--format json` as for
# `run`); the other host's lines go to stderr. Exit status: the world host's. Removes the
# namespaces and the veth pair it made, on success or failure. Needs root (ip netns, mount).
#
# Environment: VTOLFLOCK (the binary; default target/release/vtolflock), NETEM_DELAY_MS (tc
# netem delay on each side of the veth), HOST_A / HOST_B (host names; default a and b),
# BRIDGE_OFF=1 (start host b without its network: the check that nothing arrives otherwise),
# CUT_AFTER_S (take the veth down this long after the start: a link cut), KILL_BRIDGE_AFTER_S
# (SIGKILL host b's bridge, found among this script's descendants, this long after the start:
# a crashed bridge), LEFTOVERS (a file
# that gets each host's leftovers in /dev/shm and the run directory after its launcher ends).
# SIGINT or SIGTERM to this script stops both hosts' launchers cleanly (exit status 130).
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 SCENARIO [run flags…]" >&2
    exit 2
fi
scenario=$1
shift
bin=${VTOLFLOCK:-target/release/vtolflock}
host_a=${HOST_A:-a}
host_b=${HOST_B:-b}
world_args=("$@")
# The far host gets the same flags (the same Zenoh scope) without the world's outputs.
far_args=()
skip=0
for arg in "$@"; do
    if [[ $skip == 1 ]]; then skip=0; continue; fi
    case $arg in
        --summary-json) skip=1 ;;
        --summary-json=*) ;;
        *) far_args+=("$arg") ;;
    esac
done

if [[ $(id -u) != 0 ]]; then
    echo "$0: needs root (ip netns, mount); skipping" >&2
    exit 77
fi
tag=$$
ns_a=vtf-a-$tag
ns_b=vtf-b-$tag
veth_a=vtfa$tag
veth_b=vtfb$tag
pids=()
# This script's descendants, breadth first (only processes it started).
descendants() {
    local todo=("$$") p c
    while [[ ${#todo[@]} -gt 0 ]]; do
        p=${todo[0]}
        todo=("${todo[@]:1}")
        for c in $(cat /proc/"$p"/task/*/children 2>/dev/null); do
            echo "$c"
            todo+=("$c")
        done
    done
}
# The hosts' launchers: SIGTERM to one is a clean stop (its children, its namespace), and the
# wrapper around it still reports its leftovers. The wrappers themselves would die of the
# signal and leave the launchers running.
stop_launchers() {
    local p
    for p in $(descendants); do
        if [[ $(tr '\0' ' ' 2>/dev/null <"/proc/$p/cmdline") == "$bin run "*" --host "* ]]; then
            kill -TERM "$p" 2>/dev/null || true
        fi
    done
}
cleanup() {
    stop_launchers
    for p in "${pids[@]}"; do
        # The helpers (a timed cut, a timed kill) only sleep: end them; the hosts end with
        # their launchers.
        [[ " ${host_pids[*]:-} " == *" $p "* ]] || kill "$p" 2>/dev/null || true
    done
    local deadline=$((SECONDS + 30)) late=0
    for p in "${host_pids[@]:-}"; do
        while kill -0 "$p" 2>/dev/null && ((SECONDS < deadline)); do sleep 0.1; done
        kill -0 "$p" 2>/dev/null && late=1
    done
    if [[ $late == 1 ]]; then
        echo "two-hosts: a host did not stop within 30 s; killing what is left" >&2
        for p in $(descendants); do
            kill -KILL "$p" 2>/dev/null || true
        done
    fi
    wait 2>/dev/null || true
    ip netns del "$ns_a" 2>/dev/null || true
    ip netns del "$ns_b" 2>/dev/null || true
    ip link del "$veth_a" 2>/dev/null || true
}
host_pids=()
trap cleanup EXIT
trap 'exit 130' INT TERM

ip netns add "$ns_a"
ip netns add "$ns_b"
ip link add "$veth_a" type veth peer name "$veth_b"
ip link set "$veth_a" netns "$ns_a"
ip link set "$veth_b" netns "$ns_b"
ip -n "$ns_a" addr add 10.77.0.1/24 dev "$veth_a"
ip -n "$ns_b" addr add 10.77.0.2/24 dev "$veth_b"
for ns in "$ns_a" "$ns_b"; do
    ip -n "$ns" link set lo up
done
ip -n "$ns_a" link set "$veth_a" up
if [[ ${BRIDGE_OFF:-0} != 1 ]]; then
    ip -n "$ns_b" link set "$veth_b" up
fi
if [[ -n ${NETEM_DELAY_MS:-} ]]; then
    tc -n "$ns_a" qdisc add dev "$veth_a" root netem delay "${NETEM_DELAY_MS}ms"
    tc -n "$ns_b" qdisc add dev "$veth_b" root netem delay "${NETEM_DELAY_MS}ms"
fi

# One host: a private mount namespace with fresh tmpfs on /dev/shm and the run base.
host() {
    local ns=$1 name=$2
    shift 2
    mkdir -p /tmp/vtolflock
    ip netns exec "$ns" unshare --mount --propagation private -- \
        env VTOLFLOCK_HOST="$name" LEFTOVERS="${LEFTOVERS:-}" bash -c '
            mount -t tmpfs -o mode=1777,size=512m tmpfs /dev/shm
            mount -t tmpfs -o mode=0755 tmpfs /tmp/vtolflock
            set +e
            "$@"
            rc=$?
            if [[ -n $LEFTOVERS ]]; then
                # One write per host: both hosts may end at once, and one short O_APPEND write
                # is never interleaved with the other one.
                left=$(find /dev/shm /tmp/vtolflock -mindepth 1 -printf "%p ")
                printf "%s:%s\n" "$VTOLFLOCK_HOST" "$left" >>"$LEFTOVERS"
            fi
            exit $rc' bash "$@"
}

host "$ns_b" "$host_b" "$bin" run "$scenario" --host "$host_b" "${far_args[@]}" \
    > >(sed "s/^/[$host_b] /" >&2) 2>&1 &
pids+=($!)
host_pids+=($!)
if [[ -n ${KILL_BRIDGE_AFTER_S:-} ]]; then
    far=${pids[0]}
    (
        sleep "$KILL_BRIDGE_AFTER_S"
        # Descendants of host b's launcher job, breadth first; the one running `bridge`.
        todo=("$far")
        while [[ ${#todo[@]} -gt 0 ]]; do
            p=${todo[0]}
            todo=("${todo[@]:1}")
            if [[ $(tr '\0' ' ' 2>/dev/null <"/proc/$p/cmdline") == *" bridge --run-id "* ]]; then
                echo "two-hosts: killing host $host_b's bridge (pid $p)" >&2
                kill -KILL "$p"
                break
            fi
            for c in $(cat /proc/"$p"/task/*/children 2>/dev/null); do todo+=("$c"); done
        done
    ) &
    pids+=($!)
fi
if [[ -n ${CUT_AFTER_S:-} ]]; then
    (sleep "$CUT_AFTER_S"; ip -n "$ns_b" link set "$veth_b" down) &
    pids+=($!)
fi
set +e
# In the background, so that a signal to this script is handled at once (bash runs a trap
# only after the foreground command ends), then waited for.
host "$ns_a" "$host_a" "$bin" run "$scenario" --host "$host_a" "${world_args[@]}" &
world_host=$!
pids+=("$world_host")
host_pids+=("$world_host")
wait "$world_host"
rc=$?
set -e
# The far host ends by itself (the world's end, or the lost link): wait for it.
wait "${pids[0]}" 2>/dev/null || true
exit $rc
