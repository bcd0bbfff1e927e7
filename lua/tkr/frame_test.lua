-- tkr.frame_test: what the frame tests of MODEL_SPEC 1.3 share (the AP
-- drawer, lua/ap_drawer.lua, and the IE rotation, lua/ie_rotation.lua): their
-- common parameters, the secondary DOFs locked at neutral or freed, a stop
-- on a force or torque limit, and the one-phase protocol on the frame.
-- Loaded with `local frame_test = require "tkr.frame_test"`; built into tkr
-- (and tkr.fmu), never read from the file system.
--
-- Common parameters (each script adds its own drive's):
--   implant        implant model name or path to its .toml   (ps_medium)
--   flexion_deg    flexion angle, degrees                     (0)
--   axial_n        axial compression, N                       (300)
--   freq_hz        cycle frequency, Hz                        (0.125)
--   cycles         full cycles, a multiple of 0.5             (3)
--   settle_load_n  axial load of the neutral search, N        (50, MODEL_SPEC 1.3)
--   free           free secondary DOFs (comma list; "" locks all) (vv)
--   compliance     fixture-compliance hinge free              (false)
--   vv_axis_m      height of the VV axis above the FE axis, m (0.128)
--   slope_deg      extra posterior tibial slope, degrees      (0)
--   solver         quasi-static, trbdf2, dopri5 or merson     (quasi-static)
--   rtol, atol     time-integrator tolerances (atol in m, rad) (1e-4, 1e-7)
--   velocity_atol  velocity tolerance, m/s, rad/s (0: atol / dt,
--                  docs/solvers.md "Velocity tolerance")       (0)
--   dt             sample interval, s                         (0.04)

local M = {}

-- The common parameters' defaults, with `own` (the drive's) added.
function M.defaults(own)
  local d = {
    implant = "ps_medium",
    flexion_deg = 0,
    axial_n = 300,
    freq_hz = 0.125,
    cycles = 3,
    settle_load_n = 50,
    free = "vv",
    compliance = false,
    vv_axis_m = 0.128,
    slope_deg = 0,
    solver = "quasi-static",
    rtol = 1e-4,
    atol = 1e-7,
    velocity_atol = 0,
    dt = 0.04,
  }
  for k, v in pairs(own) do
    d[k] = v
  end
  return d
end

-- The secondary DOFs `dofs` (a list of names) locked at neutral, except
-- those named in `free` (a comma list): a drive table.
function M.secondary(free, dofs)
  local drive = {}
  for _, dof in ipairs(dofs) do
    drive[dof] = tkr.lock(0)
  end
  for dof in string.gmatch(free, "[^,%s]+") do
    if drive[dof] == nil then
      error("free: unknown secondary DOF '" .. dof .. "' (expected "
        .. table.concat(dofs, ", ", 1, #dofs - 1) .. " or " .. dofs[#dofs] .. ")", 2)
    end
    drive[dof] = "free"
  end
  return drive
end

-- Stop rules ending the run when |channel| exceeds `limit` (none for 0).
function M.stop_beyond(channel, limit)
  if limit > 0 then
    return { tkr.when(channel, ">", limit), tkr.when(channel, "<", -limit) }
  end
  return {}
end

-- The protocol `name` with parameters `p` (M.defaults) and its one phase.
function M.protocol(name, p, phase)
  -- A number is checked here, by its parameter's name; a profile (a
  -- script may pass one) is checked by tkr.protocol at every time.
  if type(p.axial_n) == "number" and not (p.axial_n >= 0 and p.axial_n < math.huge) then
    error("axial_n = " .. tostring(p.axial_n)
      .. ": expected an axial compression >= 0 N (the frame's actuator presses the components together)", 2)
  end
  return tkr.protocol {
    name = name,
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
    settle_load = p.settle_load_n,
    axial = p.axial_n,
    phases = { phase },
  }
end

return M
