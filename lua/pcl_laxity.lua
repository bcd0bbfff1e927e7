-- pcl_laxity.lua: AP laxity of a cruciate-retaining knee with its posterior
-- cruciate ligament on the range-of-constraint frame (MODEL_SPEC 3.3). The
-- femoral component is held at a flexion angle and is free in SI, VV and IE;
-- the insert's ML is locked. Under a constant axial compression the insert
-- settles to its neutral position, then its AP position is driven at a
-- constant rate anteriorly until the AP force passes the threshold (or the
-- travel limit: the insert's edge), then posteriorly until it passes minus
-- the threshold. Laxity: `tkr study pcl` (or docs/studies/pcl.md) splines
-- the AP displacement and force histories and reads the displacement at
-- +threshold (anterior laxity), -threshold (posterior laxity) and 0 N
-- (neutral point).
--
-- Parameters (tkr run lua/pcl_laxity.lua --set key=value ...):
--   implant       CR implant model name or path            (cr_condylar)
--   flexion_deg   flexion angle, degrees                   (0)
--   pcl           PCL slack: normal, tight, table_normal, table_tight, or none (normal)
--   release       AL release step 0..3 (0 = intact)         (0)
--   slope_deg     extra posterior tibial slope, degrees     (0)
--   axial_n       axial compression, N                      (200)
--   rate_mm_s     AP drive rate, mm/s                       (3.4)
--   threshold_n   laxity force threshold, N                 (70)
--   travel_mm     AP travel limit each way from neutral, mm (15)
--   femur_shift_mm, tibia_shift_mm  sensitivity: move every femoral (tibial)
--                 insertion by "x,y,z" mm in its own frame   ("0,0,0")
--   al_k, pm_k    sensitivity: AL / PM stiffness, N/mm^2 (0: the file's)
--   tol_n         quasi-static equilibrium tolerance, N (N m) (1e-6)
--   dt            sample interval, s                        (0.04)
--   solver        quasi-static, trbdf2, dopri5 or merson    (quasi-static)

local p = tkr.params {
  implant = "cr_condylar",
  flexion_deg = 0,
  pcl = "normal",
  release = 0,
  slope_deg = 0,
  axial_n = 200,
  rate_mm_s = 3.4,
  threshold_n = 70,
  travel_mm = 15,
  femur_shift_mm = "0,0,0",
  tibia_shift_mm = "0,0,0",
  al_k = 0,
  pm_k = 0,
  dt = 0.04,
  solver = "quasi-static",
  tol_n = 1e-6,
}

local function vec_mm(s, name)
  local v = {}
  for x in string.gmatch(s, "[^,%s]+") do
    local n = tonumber(x)
    if n == nil then error(name .. ": '" .. x .. "' is not a number (expected \"x,y,z\" in mm)") end
    v[#v + 1] = tkr.mm(n)
  end
  if #v ~= 3 then error(name .. ": expected three numbers \"x,y,z\" in mm, got " .. #v) end
  return v
end

local ligament = nil
if p.pcl ~= "none" then
  local k = {}
  if p.al_k > 0 then k.AL = p.al_k * 1e6 end
  if p.pm_k > 0 then k.PM = p.pm_k * 1e6 end
  ligament = {
    file = "pcl",
    slack = p.pcl,
    release = p.release,
    femur_shift = vec_mm(p.femur_shift_mm, "femur_shift_mm"),
    tibia_shift = vec_mm(p.tibia_shift_mm, "tibia_shift_mm"),
    stiffness = k,
  }
end

local rate = tkr.mm(p.rate_mm_s)
local travel = tkr.mm(p.travel_mm)
-- Past the threshold by a margin, so the spline has samples on both sides.
local beyond = 1.1 * p.threshold_n
local secondary = { ml = tkr.lock(0), si = "free", vv = "free", ie = "free" }
local function drive(dir)
  local d = { ap = tkr.prescribe(tkr.ramp(dir * rate), "here") }
  for k, v in pairs(secondary) do d[k] = v end
  return d
end

return tkr.protocol {
  name = "pcl_laxity",
  model = {
    implant = p.implant,
    flexion = tkr.deg(p.flexion_deg),
    slope = tkr.deg(p.slope_deg),
    ligament = ligament,
  },
  solver = p.solver,
  tol = p.tol_n,
  sample_interval = p.dt,
  settle_load = p.axial_n,
  axial = p.axial_n,
  phases = {
    { name = "anterior", duration = travel / rate, drive = drive(1),
      stop = { tkr.when("ap_force", ">", beyond, "next") } },
    { name = "posterior", duration = 2 * travel / rate, drive = drive(-1),
      stop = { tkr.when("ap_force", "<", -beyond, "end"), tkr.when("ap", "<", -travel, "end") } },
  },
}
