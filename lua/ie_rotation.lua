-- ie_rotation.lua: IE rotation on the range-of-constraint frame (MODEL_SPEC
-- 1.3). The insert settles to neutral under the 50 N settling load and stays
-- there (AP locked at neutral unless freed); the femoral component is rotated
-- about the tibial axis to +-amplitude, `cycles` full cycles at `freq_hz`,
-- under a constant axial load. SI is free; the secondary DOFs named in `free`
-- move, the others are locked at neutral. Records every channel.
--
-- Parameters (tkr run lua/ie_rotation.lua --set key=value ...):
--   implant        implant model name or path to its .toml   (ps_medium)
--   flexion_deg    flexion angle, degrees                     (0)
--   axial_n        axial compression, N                       (300)
--   amplitude_deg  IE amplitude, degrees                      (20)
--   freq_hz        cycle frequency, Hz                        (0.125)
--   cycles         full cycles, a multiple of 0.5             (3)
--   free           free secondary DOFs: ml, vv, ap (comma list; "" locks all) (vv)
--   compliance     fixture-compliance hinge free              (false)
--   vv_axis_m      height of the VV axis above the FE axis, m (0.128)
--   slope_deg      extra posterior tibial slope, degrees      (0)
--   solver         quasi-static, trbdf2, dopri5 or merson     (quasi-static)
--   dt             sample interval, s                         (0.04)

local p = tkr.params {
  implant = "ps_medium",
  flexion_deg = 0,
  axial_n = 300,
  amplitude_deg = 20,
  freq_hz = 0.125,
  cycles = 3,
  free = "vv",
  compliance = false,
  vv_axis_m = 0.128,
  slope_deg = 0,
  solver = "quasi-static",
  dt = 0.04,
}

local drive = { ml = tkr.lock(0), vv = tkr.lock(0), ap = tkr.lock(0) }
for dof in string.gmatch(p.free, "[^,%s]+") do
  if drive[dof] == nil then
    error("free: unknown secondary DOF '" .. dof .. "' (expected ml, vv or ap)")
  end
  drive[dof] = "free"
end

local a = tkr.deg(p.amplitude_deg)
local motion = tkr.cycle { lo = -a, hi = a, freq = p.freq_hz, cycles = p.cycles }
drive.ie = tkr.prescribe(motion)

return tkr.protocol {
  name = "ie_rotation",
  model = {
    implant = p.implant,
    flexion = tkr.deg(p.flexion_deg),
    compliance = p.compliance,
    vv_axis_height = p.vv_axis_m,
    slope = tkr.deg(p.slope_deg),
  },
  solver = p.solver,
  sample_interval = p.dt,
  settle_load = 50,
  axial = p.axial_n,
  phases = {
    { name = "rotation", duration = tkr.duration(motion), drive = drive },
  },
}
