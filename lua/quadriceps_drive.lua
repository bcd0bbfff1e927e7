-- quadriceps_drive.lua: the Oxford-type knee rig driven by its quadriceps
-- (MODEL_SPEC 4, issue 7: "by tendon excursion rate or by force"): from the
-- equilibrium at the start flexion, the actuator's excursion (mm, + pulled
-- in; followed at most at the motor's 5 mm/s) or the quadriceps tension (N)
-- goes linearly from `from` to `to` over `duration_s`, and the knee flexion
-- follows, one equilibrium per sample (or in time with dynamic=1). The same
-- stepper runs inside tkr.fmu (docs/fmu.md "Knee-rig protocols").
-- Output: CSV (every column with its unit), plots, Markdown summary.
--
-- Parameters (tkr run lua/quadriceps_drive.lua --set key=value ...):
--   rig           rig model name or path                 (oxford_rig)
--   button        dome, anatomic or implant              (dome)
--   start_deg     start flexion, degrees                 (40)
--   quadriceps    excursion or force                     (excursion)
--   from, to      excursion (mm) or tension (N) at the start and the end
--                 of the drive                           (0, 8)
--   duration_s    length of the drive, s                 (4)
--   dt            sample interval, s                     (0.04)
--   body_kg       weights above the hip, kg              (9.1)
--   hamstrings_kg hamstring weight, kg (-1: the rig file's) (-1)
--   dynamic       1: in time (inertia, contact damping), 0: quasi-static (0)

local p = tkr.params {
  rig = "oxford_rig",
  button = "dome",
  start_deg = 40,
  quadriceps = "excursion",
  from = 0,
  to = 8,
  duration_s = 4,
  dt = 0.04,
  body_kg = 9.1,
  hamstrings_kg = -1,
  dynamic = 0,
}

local scale = (p.quadriceps == "excursion") and 1e-3 or 1

return tkr.rig {
  name = "quadriceps_drive",
  model = { rig = p.rig, button = p.button },
  activity = "drive",
  from = tkr.deg(p.start_deg),
  quadriceps = p.quadriceps,
  profile = tkr.table { t = { 0, p.duration_s }, v = { p.from * scale, p.to * scale } },
  duration = p.duration_s,
  dt = p.dt,
  body_mass = p.body_kg,
  hamstring_mass = (p.hamstrings_kg >= 0) and p.hamstrings_kg or nil,
  dynamic = (p.dynamic ~= 0) and {} or nil,
}
