-- chair_rise.lua: chair rise on the Oxford-type knee rig as static poses
-- (MODEL_SPEC 5): the knee held at about 95 deg by the quadriceps (its
-- holding tension solved quasi-statically), then at full extension held by
-- the fixture with the quadriceps at that same tension ("matched quadriceps
-- tension"). A pose the rig model cannot reach is reported as an error
-- naming the pose, the angle reached and the residual. On the default
-- model both poses hold (docs/rig.md "Deep flexion: the groove's end").
-- Output: CSV (one row per pose, every column with its unit), plots,
-- summary with a table of the poses.
--
-- Parameters (tkr run lua/chair_rise.lua --set key=value ...):
--   rig           rig model name or path                 (oxford_rig)
--   button        dome, anatomic or implant              (dome)
--   flexed_deg    the flexed pose, degrees               (95)
--   body_kg       weights above the hip, kg              (9.1)
--   hamstrings_kg hamstring weight, kg (-1: the rig file's) (-1)
--   matched       hold the extended pose at the flexed pose's tension (true)

local p = tkr.params {
  rig = "oxford_rig",
  button = "dome",
  flexed_deg = 95,
  body_kg = 9.1,
  hamstrings_kg = -1,
  matched = true,
}

return tkr.rig {
  name = "chair_rise",
  model = { rig = p.rig, button = p.button },
  activity = "poses",
  poses = { tkr.deg(p.flexed_deg), 0 },
  match_tension = p.matched,
  body_mass = p.body_kg,
  hamstring_mass = (p.hamstrings_kg >= 0) and p.hamstrings_kg or nil,
}
