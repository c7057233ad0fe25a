#!/usr/bin/env python3
"""Markdown tables of criterion medians from target/criterion (after `cargo bench --bench backends`).

Usage: python3 benches/tables.py [target/criterion]
"""
import json
import os
import sys

ROOT = sys.argv[1] if len(sys.argv) > 1 else "target/criterion"
BACKENDS = ["nalgebra-fixed", "nalgebra-dynamic", "faer"]


def median(*parts):
    path = os.path.join(ROOT, *parts, "new", "estimates.json")
    try:
        with open(path) as f:
            return json.load(f)["median"]["point_estimate"]
    except FileNotFoundError:
        return None


def fmt(ns):
    if ns is None:
        return "–"
    if ns < 1e3:
        return f"{ns:.0f} ns"
    if ns < 1e6:
        return f"{ns / 1e3:.2f} µs"
    return f"{ns / 1e6:.2f} ms"


def table(title, header, rows):
    print(f"\n{title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(r) + " |")


# Kernels at n = 16.
rows = []
for k in ["predict", "joseph"]:
    rows.append([k] + [fmt(median(f"kernel_16_{k}", b, "16")) for b in BACKENDS])
table("kernel_16 (n = 16, m = 3)", ["kernel"] + BACKENDS, rows)
print(f"\nfaer allocating operators, predict: {fmt(median('kernel_16_predict', 'faer-allocating-operators', '16'))}")

# INS steps.
rows = []
for e in ["ekf", "eskf", "ukf"]:
    for s in ["predict", "update"]:
        rows.append([f"{e} {s}"] + [fmt(median(f"ins_step_{e}", s, b)) for b in BACKENDS])
table("ins_step (16-state INS)", ["step"] + BACKENDS, rows)

# Pieces.
pieces = ["derivative_f64", "derivative_dual16", "rk4_f64", "phi_jacobian_dual16",
          "g_jacobian_dual6", "q_gwgt", "propagate_fixed", "propagate_faer"]
table("ins_predict_pieces", ["piece", "median"],
      [[p, fmt(median("ins_predict_pieces", p))] for p in pieces])

# Flights.
d = os.path.join(ROOT, "rd08_flight")
if os.path.isdir(d):
    rows = []
    for e in sorted(os.listdir(d)):
        if e == "report":
            continue
        for p in sorted(os.listdir(os.path.join(d, e))):
            if p != "report":
                rows.append([e, p, fmt(median("rd08_flight", e, p))])
    table("rd08_flight", ["engine", "flight", "median"], rows)

# Sweeps.
NS = [6, 8, 12, 16, 32, 64, 128, 256, 512]
for group in ["sweep_kernel_predict", "sweep_kernel_joseph", "sweep_ekf_predict", "sweep_ekf_update"]:
    rows = [[str(n)] + [fmt(median(group, b, str(n))) for b in BACKENDS] for n in NS]
    table(group, ["n"] + BACKENDS, rows)
