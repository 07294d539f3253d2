#!/usr/bin/env bash
# Build the AVR firmware and run the host-compiled protocol/CRC/N100 unit test.
# Installs the Debian toolchain packages only when they are missing.
# Called from .ci/run; usable on its own: bash .ci/firmware.sh
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."

packages=(gcc-avr avr-libc binutils-avr make gcc)
# simavr is only needed by the `firmware`-marked pytest (firmware/sim harness)
if [[ "${TCAWRIST_WITH_SIMAVR:-1}" == "1" ]]; then
    packages+=(simavr libsimavr-dev libsimavrparts1)
fi

missing=()
for pkg in "${packages[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$pkg")
    fi
done

if ((${#missing[@]} > 0)); then
    echo "installing: ${missing[*]}"
    sudo=""
    if [[ "$(id -u)" -ne 0 ]]; then
        sudo="sudo"
    fi
    $sudo apt-get update
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y --no-install-recommends "${missing[@]}"
fi

avr-gcc --version | head -n 1
make -C firmware all test
if [[ -f /usr/include/simavr/sim_avr.h ]]; then
    make -C firmware sim
fi
