-- ap_drawer.lua: AP drawer on the range-of-constraint frame (MODEL_SPEC 1.3,
-- ASTM F1223 style). The femur is seated at the flexion angle, the insert
-- settles to its neutral position under the 50 N settling load, then its AP
-- position is driven from neutral to +anterior and -posterior, `cycles` full
-- cycles at `freq_hz` (smooth start and return ramps), under a constant axial
-- load. SI is free (it carries the load); the secondary DOFs named in `free`
-- move, the others are locked at neutral. Records every channel.
--
-- Parameters (tkr run lua/ap_drawer.lua --set key=value ...):
--   implant        implant model name or path to its .toml   (ps_medium)
--   flexion_deg    flexion angle, degrees                     (0)
--   axial_n        axial compression, N                       (300)
--   anterior_mm    anterior limit from neutral, mm            (5)
--   posterior_mm   posterior limit from neutral, mm           (5)
--   freq_hz        cycle frequency, Hz                        (0.125)
--   cycles         full cycles, a multiple of 0.5             (3)
--   free           free secondary DOFs: ml, vv, ie (comma list; "" locks all) (vv)
--   compliance     fixture-compliance hinge free              (false)
--   vv_axis_m      height of the VV axis above the FE axis, m (0.128)
--   slope_deg      extra posterior tibial slope, degrees      (0)
--   solver         quasi-static, trbdf2, dopri5 or merson     (quasi-static)
--   rtol, atol     time-integrator tolerances (atol in m, rad) (1e-4, 1e-7)
--   velocity_atol  velocity tolerance, m/s, rad/s (0: atol / dt,
--                  docs/solvers.md "Velocity tolerance")       (0)
--   dt             sample interval, s                         (0.04)
--   stop_force_n   end the run when |AP force| exceeds this, N (0: never)

local p = tkr.params {
  implant = "ps_medium",
  flexion_deg = 0,
  axial_n = 300,
  anterior_mm = 5,
  posterior_mm = 5,
  freq_hz = 0.125,
  cycles = 3,
  free = "vv",
  compliance = false,
  vv_axis_m = 0.128,
  slope_deg = 0,
  solver = "quasi-static",
  rtol = 1e-4,
  atol = 1e-7,
  velocity_atol = 0,
  dt = 0.04,
  stop_force_n = 0,
}

local drive = { ml = tkr.lock(0), vv = tkr.lock(0), ie = tkr.lock(0) }
for dof in string.gmatch(p.free, "[^,%s]+") do
  if drive[dof] == nil then
    error("free: unknown secondary DOF '" .. dof .. "' (expected ml, vv or ie)")
  end
  drive[dof] = "free"
end

local motion = tkr.cycle {
  lo = -tkr.mm(p.posterior_mm),
  hi = tkr.mm(p.anterior_mm),
  freq = p.freq_hz,
  cycles = p.cycles,
}
drive.ap = tkr.prescribe(motion)

local stop = {}
if p.stop_force_n > 0 then
  stop = { tkr.when("ap_force", ">", p.stop_force_n), tkr.when("ap_force", "<", -p.stop_force_n) }
end

return tkr.protocol {
  name = "ap_drawer",
  model = {
    implant = p.implant,
    flexion = tkr.deg(p.flexion_deg),
    compliance = p.compliance,
    vv_axis_height = p.vv_axis_m,
    slope = tkr.deg(p.slope_deg),
  },
  solver = p.solver,
  rtol = p.rtol,
  atol = p.atol,
  velocity_atol = (p.velocity_atol > 0) and p.velocity_atol or nil,
  sample_interval = p.dt,
  settle_load = 50,
  axial = p.axial_n,
  phases = {
    { name = "drawer", duration = tkr.duration(motion), drive = drive, stop = stop },
  },
}
