#!/bin/sh
# Bring up a real CAN interface for wlctl: bitrate, automatic bus-off recovery, link up.
# Idempotent (root): an interface already up with this bitrate and restart-ms is left alone.
#
#   sudo drivers/can-setup.sh [IFACE [BITRATE [RESTART_MS]]]     # defaults: can0 250000 100
#
# 250 kbit/s is J1939-11 (500000 for J1939-14, drivers/README.md "Network").  restart-ms 100: after a
# bus-off the kernel restarts the controller after 100 ms by itself (wlctl's BusSupervisor only
# re-opens sockets); 0 turns automatic restart off.  The bitrate can be set only while the link is down, so a change takes it down
# and up again.  drivers/wlctl.service runs this before the controller starts.
set -eu

IFACE="${1:-can0}"
BITRATE="${2:-250000}"
RESTART_MS="${3:-100}"

if [ "$(id -u)" -ne 0 ]; then
    echo "can-setup.sh: needs root (ip link set)" >&2
    exit 1
fi
if ! details="$(ip -details link show dev "$IFACE" 2>/dev/null)"; then
    echo "can-setup.sh: no interface $IFACE (adapter plugged in? its driver loaded, e.g. gs_usb, peak_usb, mcp251x?)" >&2
    exit 1
fi
if ! printf '%s\n' "$details" | grep -q '^ *can '; then
    echo "can-setup.sh: $IFACE is not a CAN controller (a vcan? use drivers/vcan-setup.sh)" >&2
    exit 1
fi

up() { printf '%s\n' "$details" | head -n 1 | grep -q '[<,]UP[,>]'; }
current_bitrate="$(printf '%s\n' "$details" | sed -n 's/.* bitrate \([0-9]*\).*/\1/p' | head -n 1)"
current_restart="$(printf '%s\n' "$details" | sed -n 's/.* restart-ms \([0-9]*\).*/\1/p' | head -n 1)"

if up && [ "$current_bitrate" = "$BITRATE" ] && [ "$current_restart" = "$RESTART_MS" ]; then
    echo "$IFACE is already up at $BITRATE bit/s, restart-ms $RESTART_MS"
    exit 0
fi
ip link set dev "$IFACE" down
ip link set dev "$IFACE" type can bitrate "$BITRATE" restart-ms "$RESTART_MS"  # restart-ms 0: no automatic restart
ip link set dev "$IFACE" up
echo "$IFACE is up at $BITRATE bit/s, restart-ms $RESTART_MS"
