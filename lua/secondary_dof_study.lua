-- secondary_dof_study.lua: the secondary degrees-of-freedom study (MODEL_SPEC
-- 1.4) and the PS validation runs (1.3), as `tkr study secondary-dof` runs
-- them: for the CR implant at 712 N, the AP drawer and IE rotation with every
-- lock/free combination of their three secondary DOFs (ML, VV and IE or AP),
-- plus the VV axis moved -5 cm and +5 cm with all secondary DOFs free; for
-- the PS implant at 300 N, both tests with and without fixture compliance.
-- 24 runs in parallel; one CSV per run and a summary table.
--
-- Parameters (tkr run lua/secondary_dof_study.lua --set key=value ...):
--   ap_limit_mm       AP drawer limits, mm                  (5)
--   ie_amplitude_deg  IE rotation amplitude, degrees         (20)
--   cycles            full cycles per run, multiple of 0.5   (3)
--   freq_hz           cycle frequency, Hz                    (0.125)
--   solver            quasi-static, trbdf2, dopri5 or merson (quasi-static)
--   only              run only the runs whose name contains this ("" = all)

local p = tkr.params {
  ap_limit_mm = 5,
  ie_amplitude_deg = 20,
  cycles = 3,
  freq_hz = 0.125,
  solver = "quasi-static",
  only = "",
}

local runs = {}

local function add(name, implant, test, free, load, model_extra)
  if p.only ~= "" and not string.find(name, p.only, 1, true) then return end
  local model = { implant = implant }
  for k, v in pairs(model_extra or {}) do model[k] = v end
  local drive_coord, third, motion
  if test == "ap" then
    local x = tkr.mm(p.ap_limit_mm)
    motion = tkr.cycle { lo = -x, hi = x, freq = p.freq_hz, cycles = p.cycles }
    drive_coord, third = "ap", "ie"
  else
    local a = tkr.deg(p.ie_amplitude_deg)
    motion = tkr.cycle { lo = -a, hi = a, freq = p.freq_hz, cycles = p.cycles }
    drive_coord, third = "ie", "ap"
  end
  local drive = { [drive_coord] = tkr.prescribe(motion) }
  for _, dof in ipairs({ "ml", "vv", third }) do
    drive[dof] = free[dof] and "free" or tkr.lock(0)
  end
  runs[#runs + 1] = tkr.protocol {
    name = name, model = model, solver = p.solver, axial = load,
    phases = { { name = test == "ap" and "drawer" or "rotation", duration = tkr.duration(motion), drive = drive } },
  }
end

local function label(free, third)
  local parts = {}
  for _, d in ipairs({ "ml", "vv", third }) do
    if free[d] then parts[#parts + 1] = d end
  end
  if #parts == 0 then return "locked" end
  return "free-" .. table.concat(parts, "-")
end

for bits = 0, 7 do
  local ml, vv, third = bits & 1 ~= 0, bits & 2 ~= 0, bits & 4 ~= 0
  local ap_free = { ml = ml, vv = vv, ie = third }
  local ie_free = { ml = ml, vv = vv, ap = third }
  add("cr_ap_" .. label(ap_free, "ie"), "cr_condylar", "ap", ap_free, 712)
  add("cr_ie_" .. label(ie_free, "ap"), "cr_condylar", "ie", ie_free, 712)
end
for _, dh in ipairs({ -0.05, 0.05 }) do
  local tag = dh < 0 and "vv_axis_minus5cm" or "vv_axis_plus5cm"
  local extra = { vv_axis_height = 0.128 + dh }
  add("cr_ap_" .. tag, "cr_condylar", "ap", { ml = true, vv = true, ie = true }, 712, extra)
  add("cr_ie_" .. tag, "cr_condylar", "ie", { ml = true, vv = true, ap = true }, 712, extra)
end
for _, compliance in ipairs({ false, true }) do
  local tag = compliance and "compliant" or "rigid"
  local extra = { compliance = compliance }
  add("ps_ap_" .. tag, "ps_medium", "ap", { vv = true }, 300, extra)
  add("ps_ie_" .. tag, "ps_medium", "ie", { vv = true }, 300, extra)
end

return tkr.sweep {
  name = "secondary_dof",
  runs = runs,
  summary = {
    { title = "peak anterior force [N]", channel = "ap_force", reduce = "max" },
    { title = "peak posterior force [N]", channel = "ap_force", reduce = "min", scale = -1 },
    { title = "peak internal torque [N m]", channel = "ie_torque", reduce = "max" },
    { title = "peak external torque [N m]", channel = "ie_torque", reduce = "min", scale = -1 },
    { title = "max secondary displacement [m]", channel = { "ml", "si" }, reduce = "maxabs" },
    { title = "max secondary rotation [rad]", channel = { "vv", "arm_deflection" }, reduce = "maxabs" },
    { title = "fewest engaged medial", channel = "engaged_springs_medial", reduce = "min" },
    { title = "fewest engaged lateral", channel = "engaged_springs_lateral", reduce = "min" },
  },
}
