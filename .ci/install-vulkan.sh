#!/usr/bin/env bash
# Mesa 25 Vulkan (lavapipe) from bookworm-backports: SAPIEN / ManiSkill need a Vulkan device even
# for state observations, and Debian 12's own Mesa 22 is rejected (docs/maniskill-notes.md).
# Idempotent; needs root and apt. The backports source is derived from the existing Debian entry.
set -euo pipefail
if dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | grep -q bpo; then
  echo "vulkan: Mesa from backports already installed"; exit 0
fi
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
  echo "vulkan: cannot install (needs root and apt); ManiSkill tests will be skipped"; exit 0
fi
src=/etc/apt/sources.list.d/debian.sources
dst=/etc/apt/sources.list.d/torchrl-stl-backports.sources
codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
if [ ! -f "$dst" ]; then
  if [ -f "$src" ]; then
    uri=$(awk '/^URIs:/ {print $2; exit}' "$src")
    key=$(awk '/^Signed-By:/ {print $2; exit}' "$src")
  elif [ -f /etc/apt/sources.list ]; then
    uri=$(awk '$1 == "deb" {print ($2 ~ /^\[/ ? $3 : $2); exit}' /etc/apt/sources.list)
    key=/usr/share/keyrings/debian-archive-keyring.gpg
  fi
  if [ -z "${uri:-}" ] || [ -z "$codename" ]; then
    echo "vulkan: no Debian apt source found to derive a backports entry from; ManiSkill tests will be skipped" >&2
    exit 0
  fi
  printf 'Types: deb\nURIs: %s\nSuites: %s-backports\nComponents: main\nSigned-By: %s\n' "$uri" "$codename" "$key" > "$dst"
fi
export DEBIAN_FRONTEND=noninteractive
if apt-get update -qq && apt-get install -y -qq -t "$codename-backports" mesa-vulkan-drivers libvulkan1 >/dev/null; then
  echo "vulkan: installed $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)"
else
  echo "vulkan: apt could not install Mesa from $codename-backports; ManiSkill tests will be skipped" >&2
fi
