#!/usr/bin/env bash
# Debian packages civic needs beyond PyPI: OSMesa, for MuJoCo's offscreen renderer on machines
# without a GPU (MUJOCO_GL=osmesa), and tmux, in which the tests drive the operator's terminal as a
# person would. Idempotent; skips what is already installed.
set -euo pipefail
needed=()
for pkg in libosmesa6 tmux; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || needed+=("$pkg")
done
if [ "${#needed[@]}" -gt 0 ]; then
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${needed[@]}" >/dev/null
fi
