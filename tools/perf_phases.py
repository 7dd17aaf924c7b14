#!/usr/bin/env python3
"""Shares of a profile's samples per phase of a training step or an inference call.

    perf record -F 2000 -g target/release/examples/profile train one 20
    perf report --no-children --sort symbol --stdio > report.txt
    python3 tools/perf_phases.py report.txt

Each symbol goes to the first phase whose pattern it matches; the largest unmatched ones are
printed on stderr."""
import re, sys
buckets = [
    ("products (gemm, packed, AMX)", r"gemm|packed::|amx|microkernel|dense_forward|LinearOp|column_sums"),
    ("attention (scores, softmax)", r"attention|softmax"),
    ("layer norm", r"layer_norm|moments"),
    ("optimiser (Adam)", r"adam"),
    ("dropout", r"dropout"),
    ("forward kinematics / loss", r"fk::|masked_l1|loss"),
    ("allocation, zeroing, copies", r"malloc|free|mi_|_mi|memset|memcpy|memmove|alloc|clear_page|page_fault|do_anonymous|zero"),
    ("threads (rayon, spin, futex, scheduler)", r"rayon|crossbeam|futex|sched|spin|run_phases|wait_until|syscall|__schedule"),
    ("element-wise and other candle ops", r"candle|binary_map|unary_map|copy_strided|index_select|reduce|affine|cmp|where_cond|Tensor"),
    ("data (batches)", r"tokens::|make_batch|window"),
]
shares = {name: 0.0 for name, _ in buckets}
other = {}
for line in open(sys.argv[1]):
    m = re.match(r"\s+([\d.]+)%\s+.*\[[.k]\]\s+(.*)$", line)
    if not m:
        continue
    pct, sym = float(m.group(1)), m.group(2).strip()
    for name, pat in buckets:
        if re.search(pat, sym, re.I):
            shares[name] += pct
            break
    else:
        other[sym] = other.get(sym, 0) + pct
print("| phase | share of samples |\n|---|---:|")
for name, _ in buckets:
    print(f"| {name} | {shares[name]:.1f}% |")
rest = sum(other.values())
print(f"| other | {rest:.1f}% |")
print("\nlargest of other:", ", ".join(f"{k} {v:.1f}%" for k, v in sorted(other.items(), key=lambda kv: -kv[1])[:8]), file=sys.stderr)
