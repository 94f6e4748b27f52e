#!/usr/bin/env bash
# Re-splits the cached device pack (../shared/device/pack.sh) into N equal parts, so that each GPU call can carry a
# part plus something else: with N = 3 (~38 MB each), the kernel cache (.warpcache, ~9 MB) travels with p2 and the
# slimmed teacher checkpoint (12.6 MB) with p3, and the third call trains at once on a warm cache instead of
# spending a call on compilation.
# usage (in the project's root, after pack.sh):  bash tools/devpack_split.sh [N]   (default 3)
set -euo pipefail
n=${1:-3}
cd "$(git rev-parse --show-toplevel)"
sum=$(. .devpack/p1/manifest && echo "$sha256")
cache=""
for c in "${DEVPACK_CACHE:-$HOME/.cache/devpack}"/*/; do  # the cached pack whose archive has this checksum
  [ -f "$c/site.tar.xz" ] && [ "$(sha256sum "$c/site.tar.xz" | cut -d' ' -f1)" = "$sum" ] && { cache=$c; break; }
done
[ -n "$cache" ] && [ -f "$cache/site.tar.xz" ] || { echo "no cached pack with sha256 $sum: run ../shared/device/pack.sh" >&2; exit 1; }
setup=$(cat .devpack/p1/setup.sh)
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && split -n "$n" -d -a 1 "$cache/site.tar.xz" part.)
rm -rf .devpack && mkdir -p .devpack
i=1
for p in "$tmp"/part.*; do
  d=.devpack/p$i; mkdir -p "$d"
  mv "$p" "$d/"; printf '%s\n' "$setup" > "$d/setup.sh"; chmod +x "$d/setup.sh"
  printf 'parts=%s\nsha256=%s\n' "$n" "$sum" > "$d/manifest"
  i=$((i + 1))
done
echo "wrote $n parts:"; du -sh .devpack/p*
