-- ap_drawer.lua: AP drawer on the range-of-constraint frame (MODEL_SPEC 1.3,
-- ASTM F1223 style). The femur is seated at the flexion angle, the insert
-- settles to its neutral position under the settling load, then its AP
-- position is driven from neutral to +anterior and -posterior, `cycles` full
-- cycles at `freq_hz` (smooth start and return ramps), under a constant axial
-- load. SI is free (it carries the load); the secondary DOFs named in `free`
-- move, the others are locked at neutral. Records every channel. What it
-- shares with ie_rotation.lua is in the built-in module tkr.frame_test
-- (lua/tkr/frame_test.lua).
--
-- Parameters (tkr run lua/ap_drawer.lua --set key=value ...):
--   implant        implant model name or path to its .toml   (ps_medium)
--   flexion_deg    flexion angle, degrees                     (0)
--   axial_n        axial compression, N                       (300)
--   anterior_mm    anterior limit from neutral, mm            (5)
--   posterior_mm   posterior limit from neutral, mm           (5)
--   freq_hz        cycle frequency, Hz                        (0.125)
--   cycles         full cycles, a multiple of 0.5             (3)
--   settle_load_n  axial load of the neutral search, N        (50, MODEL_SPEC 1.3)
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

local frame_test = require "tkr.frame_test"

local p = tkr.params(frame_test.defaults {
  anterior_mm = 5,
  posterior_mm = 5,
  stop_force_n = 0,
})

local drive = frame_test.secondary(p.free, { "ml", "vv", "ie" })
local motion = tkr.cycle {
  lo = -tkr.mm(p.posterior_mm),
  hi = tkr.mm(p.anterior_mm),
  freq = p.freq_hz,
  cycles = p.cycles,
}
drive.ap = tkr.prescribe(motion)

-- Not a tail call: the protocol's origin then names this line.
local protocol = frame_test.protocol("ap_drawer", p, {
  name = "drawer",
  duration = tkr.duration(motion),
  drive = drive,
  stop = frame_test.stop_beyond("ap_force", p.stop_force_n),
})
return protocol
