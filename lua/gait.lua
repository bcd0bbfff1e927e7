-- gait.lua: gait-like loading on the Oxford-type knee rig (MODEL_SPEC 5: about
-- 63 kg from about 25 deg, at about 7.5 deg/s): the stance-phase knee
-- extended from 25 deg towards full extension under 63 kg above the hip,
-- solved quasi-statically (one equilibrium per step, the quadriceps tension
-- that holds each pose solved; docs/rig.md). The same rig and outputs as
-- squat.lua (CSV with units, plots, summary).
--
-- Parameters (tkr run lua/gait.lua --set key=value ...):
--   rig           rig model name or path                 (oxford_rig)
--   button        dome, anatomic or implant              (dome)
--   start_deg     start flexion, degrees                 (25)
--   end_deg       end flexion, degrees (at exactly 0 deg under 63 kg the
--                 patella leaves the flange: no equilibrium; docs/rig.md) (1)
--   step_deg      flexion step, degrees                  (1)
--   rate_deg_s    extension rate, deg/s                  (7.5)
--   body_kg       weights above the hip, kg              (63)
--   hamstrings_kg hamstring weight, kg (-1: the rig file's) (-1)
--   dynamic       1: run it in time (inertia, contact damping, the motor
--                 at a constant speed; docs/rig.md "The dynamic rig"),
--                 0: quasi-static                        (0)
--   motor_mm_s    motor speed of a dynamic run, mm/s (0: the
--                 quasi-static run's mean rate)          (0)

local p = tkr.params {
  rig = "oxford_rig",
  button = "dome",
  start_deg = 25,
  end_deg = 1,
  step_deg = 1,
  rate_deg_s = 7.5,
  body_kg = 63,
  hamstrings_kg = -1,
  dynamic = 0,
  motor_mm_s = 0,
}

return tkr.rig {
  name = "gait",
  model = { rig = p.rig, button = p.button },
  activity = "squat",
  from = tkr.deg(p.start_deg),
  to = tkr.deg(p.end_deg),
  step = tkr.deg(p.step_deg),
  rate = tkr.deg(p.rate_deg_s),
  body_mass = p.body_kg,
  hamstring_mass = (p.hamstrings_kg >= 0) and p.hamstrings_kg or nil,
  dynamic = (p.dynamic ~= 0)
      and { motor_rate = (p.motor_mm_s > 0) and tkr.mm(p.motor_mm_s) or nil }
      or nil,
}
