-- astm_f1223.lua: constraint of an implant on the range-of-constraint frame
-- at a list of flexion angles and axial loads (ASTM F1223 style, MODEL_SPEC
-- 1.3): for each flexion and load, an AP drawer (VV free, ML and IE locked)
-- and an IE rotation (VV free, ML and AP locked). Runs in parallel; one CSV
-- per run and a summary of the peak forces and torques (summary.csv/.md).
-- The default implant is the CR design: the parametric PS femur has no
-- intercondylar box, so beyond about 40 deg its spine meets the femur's
-- intercondylar surface and the PS runs stop (see docs/implants.md).
--
-- Parameters (tkr run lua/astm_f1223.lua --set key=value ...):
--   implant        implant model name or path to its .toml   (cr_condylar)
--   flexions_deg   flexion angles, degrees (comma list)       (0,30,60,90)
--   loads_n        axial loads, N (comma list)                (300,712)
--   tests          which tests: ap, ie (comma list)           (ap,ie)
--   ap_limit_mm    AP drawer limit from neutral, mm           (5)
--   ie_amplitude_deg  IE amplitude, degrees                   (15)
--   freq_hz        cycle frequency, Hz                        (0.125)
--   cycles         full cycles per run, multiple of 0.5       (1)
--   solver         quasi-static, trbdf2, dopri5 or merson     (quasi-static)
--   dt             sample interval, s                         (0.04)

local p = tkr.params {
  implant = "cr_condylar",
  flexions_deg = "0,30,60,90",
  loads_n = "300,712",
  tests = "ap,ie",
  ap_limit_mm = 5,
  ie_amplitude_deg = 15,
  freq_hz = 0.125,
  cycles = 1,
  solver = "quasi-static",
  dt = 0.04,
}

local function numbers(s, what)
  local v = {}
  for x in string.gmatch(s, "[^,%s]+") do
    local n = tonumber(x)
    if n == nil then error(what .. ": '" .. x .. "' is not a number") end
    v[#v + 1] = n
  end
  if #v == 0 then error(what .. ": empty list") end
  return v
end

local want = {}
for t in string.gmatch(p.tests, "[^,%s]+") do
  if t ~= "ap" and t ~= "ie" then error("tests: unknown test '" .. t .. "' (expected ap or ie)") end
  want[t] = true
end

local runs = {}
for _, flex in ipairs(numbers(p.flexions_deg, "flexions_deg")) do
  for _, load in ipairs(numbers(p.loads_n, "loads_n")) do
    local model = { implant = p.implant, flexion = tkr.deg(flex) }
    local tag = string.format("f%g_w%g", flex, load)
    if want.ap then
      local m = tkr.cycle { lo = -tkr.mm(p.ap_limit_mm), hi = tkr.mm(p.ap_limit_mm), freq = p.freq_hz, cycles = p.cycles }
      runs[#runs + 1] = tkr.protocol {
        name = "ap_" .. tag, model = model, solver = p.solver, sample_interval = p.dt, axial = load,
        phases = { { name = "drawer", duration = tkr.duration(m),
                     drive = { ap = tkr.prescribe(m), ml = tkr.lock(0), vv = "free", ie = tkr.lock(0) } } },
      }
    end
    if want.ie then
      local a = tkr.deg(p.ie_amplitude_deg)
      local m = tkr.cycle { lo = -a, hi = a, freq = p.freq_hz, cycles = p.cycles }
      runs[#runs + 1] = tkr.protocol {
        name = "ie_" .. tag, model = model, solver = p.solver, sample_interval = p.dt, axial = load,
        phases = { { name = "rotation", duration = tkr.duration(m),
                     drive = { ie = tkr.prescribe(m), ml = tkr.lock(0), vv = "free", ap = tkr.lock(0) } } },
      }
    end
  end
end

return tkr.sweep {
  name = "astm_f1223",
  runs = runs,
  summary = {
    { title = "peak anterior force [N]", channel = "ap_force", reduce = "max" },
    { title = "peak posterior force [N]", channel = "ap_force", reduce = "min", scale = -1 },
    { title = "peak internal torque [N m]", channel = "ie_torque", reduce = "max" },
    { title = "peak external torque [N m]", channel = "ie_torque", reduce = "min", scale = -1 },
    { title = "max SI excursion [m]", channel = "si", reduce = "maxabs" },
    { title = "max VV rotation [rad]", channel = "vv", reduce = "maxabs" },
  },
}
