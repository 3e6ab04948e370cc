#!/usr/bin/env bash
# Idempotent: the Debian packages that scripts/slurm_local.sh (and so tests/test_slurm.py) needs:
# Slurm's daemons and client commands, slurmdbd with MariaDB for sacct, and munge. Safe to rerun.
set -euo pipefail

SUDO=""
if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi

need_apt=()
for pkg in slurm-wlm slurmdbd munge mariadb-server; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi
