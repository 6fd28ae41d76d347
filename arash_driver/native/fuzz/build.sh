#!/usr/bin/env bash
# Build (and optionally run) the libFuzzer target of the native decoders, fuzz_decoders.cpp.
# Optional: the suite does not need it (test/test_native_fuzz.py is its seeded run). Needs clang
# with libFuzzer and the sanitizer runtimes, e.g. on Debian 12:
#   apt-get install clang-14 libclang-rt-14-dev
# Usage:
#   arash_driver/native/fuzz/build.sh              # build into arash_driver/build/fuzz/
#   arash_driver/native/fuzz/build.sh run [SECONDS] [libFuzzer options...]   # build, seed, run
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
native="$(dirname "$here")"
repo="$(cd "$native/../.." && pwd)"
out="$repo/arash_driver/build/fuzz"
clang="${CLANGXX:-$(command -v clang++-14 || command -v clang++ || true)}"
if [[ -z "$clang" ]]; then
  echo "fuzz/build.sh: no clang++ (apt-get install clang-14 libclang-rt-14-dev)" >&2
  exit 1
fi
mkdir -p "$out/corpus"
"$clang" -std=c++17 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined \
  -I"$native" "$here/fuzz_decoders.cpp" "$native/protocol/cdr_decode.cpp" "$native/protocol/protocol.cpp" "$native/rt/text.cpp" \
  -o "$out/fuzz_decoders"
echo "fuzz/build.sh: built $out/fuzz_decoders" >&2
[[ "${1:-}" == "run" ]] || exit 0
shift
seconds="${1:-60}"
[[ $# -gt 0 ]] && shift
# Seeds: the spec's vectors (valid and invalid datagrams) and a few JointStates.
python3 - "$repo/docs/spec/protocol_vectors.json" "$out/corpus" <<'PY'
import json, struct, sys
vectors = json.load(open(sys.argv[1]))
for i, v in enumerate(vectors["valid"] + vectors["invalid"]):
    open(f"{sys.argv[2]}/vector_{i}", "wb").write(bytes.fromhex(v["hex"]))
def s(text):
    data = text + b"\0"
    return struct.pack("<I", len(data)) + data
def js(names, fields):
    body = bytearray(struct.pack("<iI", 1, 2) + s(b"base"))
    def align(n):
        body.extend(b"\0" * ((-len(body)) % n))
    align(4); body += struct.pack("<I", len(names))
    for n in names:
        align(4); body += s(n)
    for values in fields:
        align(4); body += struct.pack("<I", len(values))
        for x in values:
            align(8); body += struct.pack("<d", x)
    return b"\x00\x01\x00\x00" + bytes(body)
open(f"{sys.argv[2]}/js_valid", "wb").write(js([b"phi", b"psi", b"d"], [[0.1, 0.2, 0.3], [0, 0, 0], []]))
open(f"{sys.argv[2]}/js_names", "wb").write(js([b"x" + "é".encode() * 60, b"psi", b"d"], [[], [], [1, 2, 3]]))
PY
cd "$out"
exec ./fuzz_decoders -max_total_time="$seconds" -max_len=4096 "$@" corpus
