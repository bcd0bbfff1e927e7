"""fmpy simulate of tkr.fmu matches `tkr run` of the same script.

    python simulate.py FMU TKR_CSV

Simulates the FMU with fmpy.simulate_fmu, start values cycles=0.5, dt=0.1,
axial_n=400 (protocol ap_drawer.lua, the default) and output interval = dt,
and compares its `ap_force` column with the `ap_force [N]` column of TKR_CSV,
written by

    tkr run lua/ap_drawer.lua --set cycles=0.5 --set dt=0.1 --set axial_n=400

at equal times. Tolerance: 1e-4 x peak |ap_force| of the tkr run (the
stepped engine is bit for bit `tkr run`'s, tests/stepper.rs; the tolerance
covers the text round trip of fmpy's result file). Also checks the FMU ran
the whole protocol (8 s: 0.5 cycle at 0.125 Hz plus the two quarter-period
ramps) and that every tkr sample time has an FMU row. The spring counts
(`engaged_springs_medial`, `engaged_springs_lateral`) and the phase number
are Integer outputs in modelDescription.xml and equal the CSV's columns
exactly. Prints the worst difference; exits non-zero on failure.
"""

import csv
import os
import sys

from fmpy import read_model_description, simulate_fmu

COUNTS = ["engaged_springs_medial", "engaged_springs_lateral", "phase"]
START = {"protocol": "ap_drawer.lua", "cycles": 0.5, "dt": 0.1, "axial_n": 400.0}
REL_TOL = 1e-4


def fail(msg):
    print(f"simulate.py: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def read_tkr_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    try:
        it = header.index("time [s]")
        jf = header.index("ap_force [N]")
        jc = [header.index(f"{c} [1]") for c in COUNTS]
    except ValueError:
        fail(f"{path}: expected columns 'time [s]', 'ap_force [N]' and {COUNTS} [1], header is {header}")
    return [(float(r[it]), float(r[jf]), [float(r[j]) for j in jc]) for r in rows[1:] if r]


def main():
    if len(sys.argv) != 3:
        fail("usage: simulate.py FMU TKR_CSV")
    fmu, ref_csv = sys.argv[1], sys.argv[2]
    for p in (fmu, ref_csv):
        if not os.path.exists(p):
            fail(f"no such file: {p}")
    ref = read_tkr_csv(ref_csv)
    if len(ref) < 10:
        fail(f"{ref_csv}: only {len(ref)} rows")

    types = {v.name: v.type for v in read_model_description(fmu).modelVariables}
    for c in COUNTS:
        if types.get(c) != "Integer":
            fail(f"modelDescription.xml: '{c}' is {types.get(c)}, expected an Integer output")

    # fmpy ends the run at the first fmi2Discard (the protocol is over) and
    # records the last successful time once more.
    res = simulate_fmu(
        fmu,
        start_values=START,
        output_interval=START["dt"],
        output=["ap", "ap_force", "finished"] + COUNTS,
    )
    times = res["time"]
    forces = res["ap_force"]
    fmu_at = {}
    counts_at = {}
    for k, (t, f) in enumerate(zip(times, forces)):
        fmu_at.setdefault(round(float(t), 9), float(f))
        counts_at.setdefault(round(float(t), 9), [int(res[c][k]) for c in COUNTS])
    t_end = float(times[-1])
    if abs(t_end - ref[-1][0]) > 1e-9:
        fail(f"the FMU run ends at {t_end} s, tkr run at {ref[-1][0]} s")
    if not bool(res["finished"][-1]):
        fail("the FMU's 'finished' output is false at the end of the run")

    peak = max(abs(f) for _, f, _ in ref)
    tol = REL_TOL * peak
    worst = (0.0, None, None, None)
    for t, f_ref, n_ref in ref:
        key = round(t, 9)
        if key not in fmu_at:
            fail(f"no FMU output at t = {t} s (FMU times {sorted(fmu_at)[:5]} ...)")
        if counts_at[key] != [int(n) for n in n_ref]:
            fail(f"{COUNTS} at t = {t} s: FMU {counts_at[key]}, tkr run {n_ref}")
        d = abs(fmu_at[key] - f_ref)
        if d >= worst[0]:
            worst = (d, t, fmu_at[key], f_ref)
    d, t, f_fmu, f_ref = worst
    print(
        f"simulate.py: {len(ref)} samples, peak |ap_force| {peak:.3f} N, tolerance {tol:.3e} N "
        f"(1e-4 x peak); worst |FMU - tkr run| = {d:.3e} N at t = {t:.2f} s "
        f"(FMU {f_fmu:.9f} N, tkr run {f_ref:.9f} N)"
    )
    if d > tol:
        fail(f"worst AP force difference {d:.3e} N exceeds {tol:.3e} N")
    print("simulate.py: OK")


if __name__ == "__main__":
    main()
