-- ie_rotation.lua: IE rotation on the range-of-constraint frame (MODEL_SPEC
-- 1.3). The insert settles to neutral under the settling load and stays
-- there (AP locked at neutral unless freed); the femoral component is rotated
-- about the tibial axis to +-amplitude, `cycles` full cycles at `freq_hz`,
-- under a constant axial load. SI is free; the secondary DOFs named in `free`
-- move, the others are locked at neutral. Records every channel. What it
-- shares with ap_drawer.lua is in the built-in module tkr.frame_test
-- (lua/tkr/frame_test.lua).
--
-- Parameters (tkr run lua/ie_rotation.lua --set key=value ...):
--   implant        implant model name or path to its .toml   (ps_medium)
--   flexion_deg    flexion angle, degrees                     (0)
--   axial_n        axial compression, N                       (300)
--   amplitude_deg  IE amplitude, degrees                      (20)
--   freq_hz        cycle frequency, Hz                        (0.125)
--   cycles         full cycles, a multiple of 0.5             (3)
--   settle_load_n  axial load of the neutral search, N        (50, MODEL_SPEC 1.3)
--   free           free secondary DOFs: ml, vv, ap (comma list; "" locks all) (vv)
--   compliance     fixture-compliance hinge free              (false)
--   vv_axis_m      height of the VV axis above the FE axis, m (0.128)
--   slope_deg      extra posterior tibial slope, degrees      (0)
--   solver         quasi-static, trbdf2, dopri5 or merson     (quasi-static)
--   rtol, atol     time-integrator tolerances (atol in m, rad) (1e-4, 1e-7)
--   velocity_atol  velocity tolerance, m/s, rad/s (0: atol / dt,
--                  docs/solvers.md "Velocity tolerance")       (0)
--   dt             sample interval, s                         (0.04)
--   stop_torque_nm end the run when |IE torque| exceeds this, N m (0: never)

local frame_test = require "tkr.frame_test"

local p = tkr.params(frame_test.defaults {
  amplitude_deg = 20,
  stop_torque_nm = 0,
})

local drive = frame_test.secondary(p.free, { "ml", "vv", "ap" })
local a = tkr.deg(p.amplitude_deg)
local motion = tkr.cycle { lo = -a, hi = a, freq = p.freq_hz, cycles = p.cycles }
drive.ie = tkr.prescribe(motion)

-- Not a tail call: the protocol's origin then names this line.
local protocol = frame_test.protocol("ie_rotation", p, {
  name = "rotation",
  duration = tkr.duration(motion),
  drive = drive,
  stop = frame_test.stop_beyond("ie_torque", p.stop_torque_nm),
})
return protocol
