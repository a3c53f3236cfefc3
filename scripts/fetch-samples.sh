#!/usr/bin/env bash
# Lays out the real sample volumes under data/samples/ (idempotent):
#   cranium.raw   CT head from Debian's invesalius-examples (Cranium.inv3 is a gzip tar;
#                 its matrix.dat is int16 LE 256x256x108, x fastest, 0.957x0.957x1.5 mm)
#   ch2.nii.gz    MRI brain template from Debian's mricron-data (uint8 181x217x181, 1 mm)
set -euo pipefail
cd "$(dirname "$0")/.."
out=data/samples
mkdir -p "$out"
inv=/usr/share/doc/invesalius-examples/examples/Cranium.inv3
ch2=/usr/share/mricron/templates/ch2.nii.gz
for f in "$inv" "$ch2"; do
  [[ -f $f ]] || { echo "fetch-samples: $f missing; run scripts/install-deps.sh" >&2; exit 1; }
done
if [[ ! -f $out/cranium.raw ]]; then
  tmp=$(mktemp -d)
  tar -xzf "$inv" -C "$tmp"
  m=$(find "$tmp" -name matrix.dat | head -n 1)
  size=$(stat -c %s "$m")
  if [[ $size -ne $((256 * 256 * 108 * 2)) ]]; then
    echo "fetch-samples: unexpected matrix.dat size $size" >&2; rm -rf "$tmp"; exit 1
  fi
  mv "$m" "$out/cranium.raw.tmp" && mv "$out/cranium.raw.tmp" "$out/cranium.raw"
  rm -rf "$tmp"
fi
cp -u "$ch2" "$out/ch2.nii.gz"
cat > "$out/README" <<'TXT'
cranium.raw  int16 little-endian 256x256x108, spacing 0.957x0.957x1.5 mm (CT head)
             voltree import data/samples/cranium.raw --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5
ch2.nii.gz   uint8 181x217x181, 1 mm (MRI brain, NIfTI-1)
TXT
echo "fetch-samples: data/samples ready"
