#!/bin/sh
# Create and bring up a virtual SocketCAN interface (default vcan0) on a real Linux host.
# Idempotent: an existing vcan interface is only set up; running it twice changes nothing.
#
#   sudo drivers/vcan-setup.sh [IFACE]        # then e.g. `candump vcan0` (can-utils)
#
# wlctl's production bus is `socketcan` on can0 (a real controller: drivers/can-setup.sh sets its
# bitrate) or vcan0 for bench tests, where tests/test_hil.py runs the simulator and the controller
# as separate processes.  On a kernel without CAN, tools/vcan_run.py boots a User-Mode Linux guest
# that has vcan0 and runs a command in it.
set -eu

IFACE="${1:-vcan0}"

if [ "$(id -u)" -ne 0 ]; then
    echo "vcan-setup.sh: needs root (modprobe, ip link)" >&2
    exit 1
fi

if ip link show dev "$IFACE" >/dev/null 2>&1; then
    kind="$(ip -details link show dev "$IFACE" | sed -n 's/^ *\(vcan\|vxcan\|can\) .*/\1/p' | head -n 1)"
    if [ "$kind" != "vcan" ]; then
        echo "vcan-setup.sh: $IFACE exists but is not a vcan interface (${kind:-unknown type})" >&2
        exit 1
    fi
else
    # vcan may be built into the kernel, in which case there is no module to load.
    if [ ! -d /sys/module/vcan ]; then
        modprobe vcan || { echo "vcan-setup.sh: cannot load the vcan module (kernel without CAN?)" >&2; exit 1; }
    fi
    ip link add dev "$IFACE" type vcan
fi

ip link set up dev "$IFACE"
echo "$IFACE is up"
