-- micromotion.lua: cementless femoral micromotion (MODEL_SPEC 5) on the
-- Oxford-type knee rig with the CR implant and the retained PCL rope
-- (models/rigs/oxford_rig_cr.toml: 996 N per unit strain, 270 N at 30 deg):
-- squat, gait-like loading and chair rise with 9 kg hamstrings, each run once, then both CR fixation designs (5 and 7 deg
-- anterior cut) analysed on every activity: per cut plane the trial maximum
-- of the micromotion from the baseline at peak quadriceps force, actual and
-- as three displacement sensors report it, against 150 um. Tables:
-- micromotion.csv / micromotion.md. `tkr study micromotion`,
-- docs/micromotion.md (what is run and why it departs from MODEL_SPEC 5
-- where the quasi-static rig model cannot follow).
--
-- Parameters (tkr run lua/micromotion.lua --set key=value ...):
--   step_deg       squat and gait flexion step, degrees     (1)
--   rig            rig model name or path                    ("oxford_rig_cr")
--   designs        comma list of fixation designs           ("cr_5deg,cr_7deg")
--   bone           "design" (each file's), foam or osteoporotic ("design")
--   hamstrings_kg  hamstring weight, kg                      (9)
--   height_mm      patellar height of every activity          (35)
--   chair_deg      flexed pose of the chair rise, degrees    (95)

local p = tkr.params {
  step_deg = 1,
  rig = "oxford_rig_cr",
  designs = "cr_5deg,cr_7deg",
  bone = "design",
  hamstrings_kg = 9,
  height_mm = 35,
  chair_deg = 95,
}

local designs = {}
for d in string.gmatch(p.designs, "[^,%s]+") do
  designs[#designs + 1] = d
end

-- Squat: about 16 kg from about 60 deg (to 4 deg: below it the rig finds
-- no equilibrium under 16 kg and the hamstrings). Tolerance 0.01 N (1e-5 of
-- the ~1000 N joint loads): near 4 deg, with one PF spring engaged, Newton
-- stalls at a few 1e-3 N on the CR rig.
local squat = tkr.load_protocol("squat.lua", {
  rig = p.rig,
  tol_n = 0.01,
  body_kg = 16,
  start_deg = 60,
  end_deg = 4,
  step_deg = p.step_deg,
  hamstrings_kg = p.hamstrings_kg,
  height_mm = p.height_mm,
}, "squat")

-- Gait-like: about 63 kg from about 25 deg, at the same 35 mm patellar
-- height (the tubercle calibrated under the 63 kg load).
local gait = tkr.load_protocol("gait.lua", {
  rig = p.rig,
  step_deg = p.step_deg,
  end_deg = 4,
  hamstrings_kg = p.hamstrings_kg,
}, "gait")

-- Chair rise: static poses at about 95 deg and at full extension, with
-- matched quadriceps tension (MODEL_SPEC 5), the 9 kg hamstrings hung.
local chair = tkr.load_protocol("chair_rise.lua", {
  rig = p.rig,
  flexed_deg = p.chair_deg,
  hamstrings_kg = p.hamstrings_kg,
}, "chair_rise")

return tkr.micromotion_study {
  name = "micromotion",
  designs = designs,
  bone = (p.bone ~= "design") and p.bone or nil,
  runs = { squat, gait, chair },
  patellar_height = {
    squat = tkr.mm(p.height_mm),
    gait = tkr.mm(p.height_mm),
    chair_rise = tkr.mm(p.height_mm),
  },
}
