"""fmpy simulate of tkr.fmu running the knee rig's squat matches `tkr run`.

    python rig_simulate.py FMU TKR_CSV [SETTINGS]

Simulates the FMU with fmpy.simulate_fmu, protocol squat.lua and the
`settings` SETTINGS (default start_deg=40;end_deg=30, the quasi-static
squat), output interval 1/15 s (half the squat's 1 deg step at 7.5 deg/s),
and compares it with TKR_CSV, written by

    tkr run lua/squat.lua --set start_deg=40 --set end_deg=30

The stepped FMU solves its poses at its own communication points (where the
5 mm/s motor binds it slows the squat within the step, as `tkr run` slows
its 1 deg steps), so the two are compared as curves: the FMU's quadriceps
tension at each of its knee flexions against the tkr run curve
interpolated there, within 0.5 % of the peak tension. Also: the FMU run
ends (`finished`) at the squat's last pose (knee flexion within 1e-6 rad).
Run with TKR_MODELS pointing nowhere: the FMU must find its rig, implant
and meshes in its own resources. Exits non-zero on failure.
"""

import csv
import os
import sys

from fmpy import simulate_fmu

REL_TOL = 5e-3
H = 1.0 / 15.0


def fail(msg):
    print(f"rig_simulate.py: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def read_tkr_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    try:
        jf = header.index("knee_flexion [rad]")
        jt = header.index("quadriceps_tension [N]")
    except ValueError:
        fail(f"{path}: expected knee_flexion [rad] and quadriceps_tension [N], header is {header}")
    return [(float(r[jf]), float(r[jt])) for r in rows[1:] if r]


def interp(curve, f):
    for (fa, ta), (fb, tb) in zip(curve, curve[1:]):
        if (fa - f) * (fb - f) <= 0.0 and fa != fb:
            x = (f - fa) / (fb - fa)
            return ta + x * (tb - ta)
    return None


def main():
    if len(sys.argv) not in (3, 4):
        fail("usage: rig_simulate.py FMU TKR_CSV [SETTINGS]")
    fmu, ref_csv = sys.argv[1], sys.argv[2]
    settings = sys.argv[3] if len(sys.argv) == 4 else "start_deg=40;end_deg=30"
    ref = read_tkr_csv(ref_csv)
    if len(ref) < 5:
        fail(f"{ref_csv}: only {len(ref)} rows")
    res = simulate_fmu(
        fmu,
        start_values={"protocol": "squat.lua", "settings": settings},
        stop_time=60.0,
        output_interval=H,
        output=["knee_flexion", "quadriceps_tension", "quadriceps_excursion", "finished"],
    )
    if not bool(res["finished"][-1]):
        fail("the FMU's 'finished' output is false at the end of the run")
    peak = max(t for _, t in ref)
    worst = (0.0, None)
    for f, t in zip(res["knee_flexion"], res["quadriceps_tension"]):
        t_ref = interp(ref, float(f))
        if t_ref is None:
            fail(f"FMU knee flexion {f} rad is outside the tkr run squat")
        d = abs(float(t) - t_ref)
        if d >= worst[0]:
            worst = (d, float(f))
    last = float(res["knee_flexion"][-1])
    if abs(last - ref[-1][0]) > 1e-6:
        fail(f"the FMU ends at {last} rad, tkr run at {ref[-1][0]} rad")
    d, f = worst
    print(
        f"rig_simulate.py: {len(res)} FMU rows, {len(ref)} tkr run rows, peak tension {peak:.1f} N; "
        f"worst |FMU - tkr run| = {d:.3f} N at {f * 57.29577951308232:.2f} deg "
        f"(tolerance {REL_TOL * peak:.2f} N)"
    )
    if d > REL_TOL * peak:
        fail(f"worst tension difference {d:.3f} N exceeds {REL_TOL * peak:.3f} N")
    print("rig_simulate.py: OK")


if __name__ == "__main__":
    main()
