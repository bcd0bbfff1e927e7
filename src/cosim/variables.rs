//! The FMU's variables from one table: the fixed protocol/settings
//! parameters, the default script's declared parameters, the coupling inputs
//! and every engine channel as an output. The table is generated at build
//! time from the default script and model, written to `modelDescription.xml`
//! and to `resources/variables.tsv`; an instance reads the TSV back, so the
//! XML and the running code cannot disagree.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::lua::{Limits, ParamValue, Script};
use crate::output::{Channel, Kind};
use crate::protocol::exec::{build_frame, channels_of, Channels};
use crate::protocol::spec::Plan;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VarType {
    Real,
    Integer,
    Boolean,
    String,
}

impl VarType {
    pub fn xml(self) -> &'static str {
        match self {
            VarType::Real => "Real",
            VarType::Integer => "Integer",
            VarType::Boolean => "Boolean",
            VarType::String => "String",
        }
    }
}

/// What a variable is bound to.
#[derive(Clone, Debug, PartialEq)]
pub enum Role {
    /// The protocol script (name in resources/lua, or a path).
    Protocol,
    /// Extra `key=value;key=value` script parameters.
    Settings,
    /// A parameter the default script declares (passed as `--set` when the
    /// master set it).
    ScriptParam(String),
    /// A coupling input.
    Input(InputVar),
    /// Boolean output: the protocol has ended.
    Finished,
    /// Constant String output: the engine build of the running library
    /// ([`crate::build_id`]; the packed text is replaced by the library's
    /// own when an instance reads the table).
    EngineBuild,
    /// Constant String output: SHA-256 of the FMU's binary and of every
    /// packed script and model file (written when packing).
    ResourcesDigest,
    /// A channel output, by channel name.
    Channel(String),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputVar {
    ApMode,
    Ap,
    IeMode,
    Ie,
    AxialOn,
    Axial,
    FlexionOn,
    Flexion,
    QuadMode,
    Quad,
}

impl InputVar {
    const ALL: [(InputVar, &'static str); 10] = [
        (InputVar::ApMode, "ap_input_mode"),
        (InputVar::Ap, "ap_input"),
        (InputVar::IeMode, "ie_input_mode"),
        (InputVar::Ie, "ie_input"),
        (InputVar::AxialOn, "axial_input_on"),
        (InputVar::Axial, "axial_input"),
        (InputVar::FlexionOn, "flexion_input_on"),
        (InputVar::Flexion, "flexion_input"),
        (InputVar::QuadMode, "quadriceps_input_mode"),
        (InputVar::Quad, "quadriceps_input"),
    ];
}

#[derive(Clone, Debug, PartialEq)]
pub struct Variable {
    pub vr: u32,
    pub name: String,
    pub ty: VarType,
    /// "parameter", "input" or "output".
    pub causality: &'static str,
    /// "fixed", "discrete" or "continuous".
    pub variability: &'static str,
    /// Start value as written in the XML (None for calculated outputs).
    pub start: Option<String>,
    pub unit: String,
    pub description: String,
    pub role: Role,
}

/// startTime, stopTime, stepSize of the default protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DefaultExperiment {
    pub start: f64,
    pub stop: f64,
    pub step: f64,
}

/// Display unit of an SI unit (m shown as mm, rad as deg).
fn display_unit(unit: &str) -> Option<(&'static str, f64)> {
    match unit {
        "m" => Some(("mm", 1000.0)),
        "rad" => Some(("deg", 180.0 / std::f64::consts::PI)),
        _ => None,
    }
}

/// A packaged script with its default parameters: the script, its protocol
/// and its channels (implants and ligaments resolved in `models`).
fn script_channels(
    script: &Path,
    models: &Path,
) -> Result<(Script, crate::protocol::spec::Protocol, Channels)> {
    let (s, plan) = Script::load(script, &[], Limits::default())?;
    let Plan::Single(mut p) = plan else {
        return Err(Error::parameter(
            script.display().to_string(),
            "protocol",
            "a sweep",
            "a script that returns one tkr.protocol{...}",
        ));
    };
    crate::protocol::exec::resolve_models_in(&mut p, models)?;
    let implant = crate::protocol::exec::load_implant(&p)?;
    let frame = build_frame(&p, implant)?;
    let ch = channels_of(&p, &frame)?;
    Ok((s, p, ch))
}

/// The table for the default script `script` (its parameters) run on its
/// model (its channels), then the channels of the `extra` scripts (with
/// their defaults) that the default lacks (e.g. the PCL's of
/// `pcl_laxity.lua`), so another packaged protocol's outputs exist too; a
/// channel the running protocol lacks reads 0. Implants resolved in `models`.
pub fn build_table(
    script: &Path,
    extra: &[PathBuf],
    models: &Path,
) -> Result<(Vec<Variable>, DefaultExperiment)> {
    let (s, p, ch) = script_channels(script, models)?;
    let fname = script
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut v = control_variables(fname);
    push_param_variables(&mut v, &s);
    push_channel_variables(&mut v, &ch, extra, models)?;
    let ex = DefaultExperiment {
        start: 0.0,
        stop: p.duration(),
        step: p.sample_interval,
    };
    Ok((v, ex))
}

/// The variables before the script's parameters: the protocol (`fname`)
/// and settings parameters, the inputs, and the status outputs.
fn control_variables(fname: String) -> Vec<Variable> {
    let mut v = Vec::new();
    v.push(Variable {
        vr: 1,
        name: "protocol".into(),
        ty: VarType::String,
        causality: "parameter",
        variability: "fixed",
        start: Some(fname),
        unit: String::new(),
        description: "protocol script: a name in the FMU's resources/lua or a path".into(),
        role: Role::Protocol,
    });
    v.push(Variable {
        vr: 2,
        name: "settings".into(),
        ty: VarType::String,
        causality: "parameter",
        variability: "fixed",
        start: Some(String::new()),
        unit: String::new(),
        description: "more script parameters as key=value;key=value (as tkr run --set)".into(),
        role: Role::Settings,
    });
    push_input_variables(&mut v);
    v.push(Variable {
        vr: 20,
        name: "finished".into(),
        ty: VarType::Boolean,
        causality: "output",
        variability: "discrete",
        start: None,
        unit: String::new(),
        description: "the protocol has ended (complete, a stop rule or dislocation)".into(),
        role: Role::Finished,
    });
    // What a result depends on besides the parameters (the Dask sweep's
    // record key): the engine and the packed scripts and models.
    v.push(Variable {
        vr: 21,
        name: "engine_build".into(),
        ty: VarType::String,
        causality: "output",
        variability: "constant",
        start: Some(crate::build_id().to_string()),
        unit: String::new(),
        description: "the engine build of the FMU's binary (version and a digest of its sources, as tkr --version)".into(),
        role: Role::EngineBuild,
    });
    v.push(Variable {
        vr: 22,
        name: "resources_digest".into(),
        ty: VarType::String,
        causality: "output",
        variability: "constant",
        start: Some(String::new()),
        unit: String::new(),
        description: "SHA-256 of the FMU's binary and of every packed script and model file".into(),
        role: Role::ResourcesDigest,
    });
    v
}

/// The inputs, one per [`InputVar`], from value reference 10.
fn push_input_variables(v: &mut Vec<Variable>) {
    let inputs: [(&str, VarType, &str, &str); 10] = [
        (
            "0",
            VarType::Integer,
            "",
            "AP drive: 0 script, 1 ap_input is a displacement from neutral (m), 2 a force (N)",
        ),
        (
            "0",
            VarType::Real,
            "",
            "AP displacement (m) or force (N), by ap_input_mode",
        ),
        (
            "0",
            VarType::Integer,
            "",
            "IE drive: 0 script, 1 ie_input is an angle (rad), 2 a torque (N m)",
        ),
        (
            "0",
            VarType::Real,
            "",
            "IE angle (rad) or torque (N m), by ie_input_mode",
        ),
        (
            "false",
            VarType::Boolean,
            "",
            "axial load from axial_input instead of the script",
        ),
        (
            "0",
            VarType::Real,
            "N",
            "axial compression when axial_input_on",
        ),
        (
            "false",
            VarType::Boolean,
            "",
            "flexion angle from flexion_input instead of the model",
        ),
        (
            "0",
            VarType::Real,
            "rad",
            "flexion angle when flexion_input_on",
        ),
        (
            "0",
            VarType::Integer,
            "",
            "knee-rig quadriceps drive: 0 script, 1 quadriceps_input is the actuator excursion from the start pose (m, + pulled in; followed at most at the motor's rate), 2 the tension (N)",
        ),
        (
            "0",
            VarType::Real,
            "",
            "knee-rig actuator excursion (m) or quadriceps tension (N), by quadriceps_input_mode",
        ),
    ];
    for (k, ((iv, name), (start, ty, unit, desc))) in InputVar::ALL.iter().zip(inputs).enumerate() {
        v.push(Variable {
            vr: 10 + k as u32,
            name: name.to_string(),
            ty,
            causality: "input",
            variability: if ty == VarType::Real {
                "continuous"
            } else {
                "discrete"
            },
            start: Some(start.to_string()),
            unit: unit.to_string(),
            description: desc.to_string(),
            role: Role::Input(*iv),
        });
    }
}

/// The default script's parameters, from value reference 100.
fn push_param_variables(v: &mut Vec<Variable>, s: &Script) {
    for (k, (name, default)) in s.params().iter().enumerate() {
        let (ty, start) = match default {
            ParamValue::Number(x) => (VarType::Real, format!("{x}")),
            ParamValue::Bool(b) => (VarType::Boolean, format!("{b}")),
            ParamValue::Text(t) => (VarType::String, t.clone()),
        };
        v.push(Variable {
            vr: 100 + k as u32,
            name: name.clone(),
            ty,
            causality: "parameter",
            variability: "fixed",
            start: Some(start),
            unit: String::new(),
            description: format!("parameter of the default script (tkr run --set {name}=...)"),
            role: Role::ScriptParam(name.clone()),
        });
    }
}

/// A channel as an output: a physical quantity a continuous Real (a
/// dimensionless "1" has no FMI unit), a count a discrete Integer (FMI
/// 2.0 gives Integer no unit; the description says it is a count).
fn channel_variable(vr: u32, c: &Channel, description: String) -> Variable {
    let count = c.kind == Kind::Integer;
    Variable {
        vr,
        name: c.name.clone(),
        ty: if count {
            VarType::Integer
        } else {
            VarType::Real
        },
        causality: "output",
        variability: if count { "discrete" } else { "continuous" },
        start: None,
        unit: if c.unit == "1" {
            String::new()
        } else {
            c.unit.clone()
        },
        description,
        role: Role::Channel(c.name.clone()),
    }
}

/// The outputs: the default script's channels from value reference 1000,
/// then those of the `extra` scripts and of the knee rig that it lacks.
fn push_channel_variables(
    v: &mut Vec<Variable>,
    ch: &Channels,
    extra: &[PathBuf],
    models: &Path,
) -> Result<()> {
    for (k, c) in ch.all.iter().enumerate() {
        if c.name != "time" {
            v.push(channel_variable(1000 + k as u32, c, c.description.clone()));
        }
    }
    let mut next = v.iter().map(|x| x.vr).max().unwrap_or(1000) + 1;
    for e in extra {
        let (_, _, ech) = script_channels(e, models)?;
        let fname = e
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        for c in &ech.all {
            if c.name == "time" || v.iter().any(|x| x.name == c.name) {
                continue;
            }
            let d = format!(
                "{} (with {fname}; 0 in protocols without it)",
                c.description
            );
            v.push(channel_variable(next, c, d));
            next += 1;
        }
    }
    // The knee rig's channels (rig protocols, e.g. squat.lua): the same
    // names and units as `tkr run`'s CSV.
    for c in crate::rig::squat_channels().iter() {
        if c.name == "time" || v.iter().any(|x| x.name == c.name) {
            continue;
        }
        let d = format!(
            "{} (knee-rig protocols; 0 in test-frame protocols)",
            c.description
        );
        v.push(channel_variable(next, c, d));
        next += 1;
    }
    Ok(())
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `modelDescription.xml` (FMI 2.0 Co-Simulation) for the table.
pub fn model_description(vars: &[Variable], guid: &str, ex: &DefaultExperiment) -> String {
    let mut x = String::new();
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        x,
        r#"<fmiModelDescription fmiVersion="2.0" modelName="tkr" guid="{guid}" description="tkr: total-knee-replacement bench tests (test frame, knee rig, contact, Lua protocols)" generationTool="tkr {}" version="{}" variableNamingConvention="flat" numberOfEventIndicators="0">"#,
        env!("CARGO_PKG_VERSION"),
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(
        x,
        r#"  <CoSimulation modelIdentifier="tkr" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true" canInterpolateInputs="false" canRunAsynchronuously="false" providesDirectionalDerivative="false"/>"#
    );
    let mut units: Vec<&str> = vars
        .iter()
        .map(|v| v.unit.as_str())
        .filter(|u| !u.is_empty())
        .collect();
    units.sort();
    units.dedup();
    let _ = writeln!(x, "  <UnitDefinitions>");
    for u in &units {
        let base = match *u {
            "m" => r#"<BaseUnit m="1"/>"#.to_string(),
            "rad" => r#"<BaseUnit rad="1"/>"#.to_string(),
            "N" => r#"<BaseUnit kg="1" m="1" s="-2"/>"#.to_string(),
            "N m" => r#"<BaseUnit kg="1" m="2" s="-2"/>"#.to_string(),
            "s" => r#"<BaseUnit s="1"/>"#.to_string(),
            _ => String::new(),
        };
        let disp = display_unit(u)
            .map(|(d, f)| format!(r#"<DisplayUnit name="{d}" factor="{f}"/>"#))
            .unwrap_or_default();
        let _ = writeln!(x, r#"    <Unit name="{}">{base}{disp}</Unit>"#, esc(u));
    }
    let _ = writeln!(x, "  </UnitDefinitions>");
    let _ = writeln!(
        x,
        r#"  <LogCategories>
    <Category name="logStatusError" description="errors"/>
    <Category name="logStatusWarning" description="warnings"/>
    <Category name="logEvents" description="phase changes and the end of the protocol"/>
    <Category name="logAll" description="every call"/>
  </LogCategories>"#
    );
    let _ = writeln!(
        x,
        r#"  <DefaultExperiment startTime="{}" stopTime="{}" stepSize="{}"/>"#,
        ex.start, ex.stop, ex.step
    );
    let _ = writeln!(x, "  <ModelVariables>");
    for v in vars {
        let initial = match (v.causality, v.variability) {
            // A constant output has its value as its start (FMI 2.0 table
            // of causality, variability and initial).
            ("output", "constant") => r#" initial="exact""#,
            ("output", _) => r#" initial="calculated""#,
            ("parameter", _) => r#" initial="exact""#,
            _ => "",
        };
        let _ = writeln!(
            x,
            r#"    <ScalarVariable name="{}" valueReference="{}" causality="{}" variability="{}"{initial} description="{}">"#,
            esc(&v.name),
            v.vr,
            v.causality,
            v.variability,
            esc(&v.description)
        );
        let mut attrs = String::new();
        if let Some(s) = &v.start {
            let _ = write!(attrs, r#" start="{}""#, esc(s));
        }
        if v.ty == VarType::Real && !v.unit.is_empty() {
            let _ = write!(attrs, r#" unit="{}""#, esc(&v.unit));
            if let Some((d, _)) = display_unit(&v.unit) {
                let _ = write!(attrs, r#" displayUnit="{d}""#);
            }
        }
        let _ = writeln!(x, "      <{}{attrs}/>", v.ty.xml());
        let _ = writeln!(x, "    </ScalarVariable>");
    }
    let _ = writeln!(x, "  </ModelVariables>");
    let _ = writeln!(x, "  <ModelStructure>");
    let outputs: Vec<usize> = vars
        .iter()
        .enumerate()
        .filter(|(_, v)| v.causality == "output")
        .map(|(i, _)| i + 1)
        .collect();
    let _ = writeln!(x, "    <Outputs>");
    for i in &outputs {
        let _ = writeln!(x, r#"      <Unknown index="{i}"/>"#);
    }
    let _ = writeln!(x, "    </Outputs>");
    // InitialUnknowns are the calculated outputs (not the constants).
    let _ = writeln!(x, "    <InitialUnknowns>");
    for i in outputs
        .iter()
        .filter(|&&i| vars[i - 1].variability != "constant")
    {
        let _ = writeln!(x, r#"      <Unknown index="{i}"/>"#);
    }
    let _ = writeln!(x, "    </InitialUnknowns>");
    let _ = writeln!(x, "  </ModelStructure>");
    let _ = writeln!(x, "</fmiModelDescription>");
    x
}

fn role_text(r: &Role) -> String {
    match r {
        Role::Protocol => "protocol".into(),
        Role::Settings => "settings".into(),
        Role::ScriptParam(n) => format!("param:{n}"),
        Role::Input(i) => format!(
            "input:{}",
            InputVar::ALL
                .iter()
                .find(|(x, _)| x == i)
                .map(|(_, n)| *n)
                .unwrap_or("")
        ),
        Role::Finished => "finished".into(),
        Role::EngineBuild => "engine_build".into(),
        Role::ResourcesDigest => "resources_digest".into(),
        Role::Channel(n) => format!("channel:{n}"),
    }
}

/// The table as TSV (one variable per line), read back by [`read_table`].
pub fn write_table(vars: &[Variable]) -> String {
    let mut s = String::from("# vr\tname\ttype\tcausality\tvariability\tstart\tunit\trole\n");
    for v in vars {
        let _ = writeln!(
            s,
            "{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}",
            v.vr,
            v.name,
            v.ty.xml(),
            v.causality,
            v.variability,
            v.start.clone().map_or("-".to_string(), |x| format!("={x}")),
            v.unit,
            role_text(&v.role)
        );
    }
    s
}

/// Parse `variables.tsv`; errors name the file and line.
pub fn read_table(text: &str, file: &str) -> Result<Vec<Variable>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let bad = |what: &str| Error::format(file, format!("line {}", i + 1), what.to_string());
        let f: Vec<&str> = line.split('\t').collect();
        if f.len() != 8 {
            return Err(bad("expected 8 tab-separated fields"));
        }
        let ty = match f[2] {
            "Real" => VarType::Real,
            "Integer" => VarType::Integer,
            "Boolean" => VarType::Boolean,
            "String" => VarType::String,
            _ => return Err(bad("unknown type")),
        };
        let stat = |s: &str| -> Option<&'static str> {
            [
                "parameter",
                "input",
                "output",
                "fixed",
                "discrete",
                "continuous",
                "constant",
            ]
            .into_iter()
            .find(|x| *x == s)
        };
        let role = if let Some(n) = f[7].strip_prefix("param:") {
            Role::ScriptParam(n.into())
        } else if let Some(n) = f[7].strip_prefix("channel:") {
            Role::Channel(n.into())
        } else if let Some(n) = f[7].strip_prefix("input:") {
            Role::Input(
                InputVar::ALL
                    .iter()
                    .find(|(_, x)| *x == n)
                    .map(|(v, _)| *v)
                    .ok_or_else(|| bad("unknown input"))?,
            )
        } else {
            match f[7] {
                "protocol" => Role::Protocol,
                "settings" => Role::Settings,
                "finished" => Role::Finished,
                "engine_build" => Role::EngineBuild,
                "resources_digest" => Role::ResourcesDigest,
                _ => return Err(bad("unknown role")),
            }
        };
        // The engine build reported is the running library's, whatever
        // build packed the table: a binary swapped into an FMU says so.
        let start = match role {
            Role::EngineBuild => Some(crate::build_id().to_string()),
            _ => f[5].strip_prefix('=').map(str::to_string),
        };
        out.push(Variable {
            vr: f[0]
                .parse()
                .map_err(|_| bad("value reference is not a number"))?,
            name: f[1].into(),
            ty,
            causality: stat(f[3]).ok_or_else(|| bad("unknown causality"))?,
            variability: stat(f[4]).ok_or_else(|| bad("unknown variability"))?,
            start,
            unit: f[6].into(),
            description: String::new(),
            role,
        });
    }
    Ok(out)
}

/// `documentation/index.html`: the variables and the protocols.
pub fn documentation(vars: &[Variable], scripts: &[(String, String)]) -> String {
    let mut h = String::from(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>tkr.fmu</title></head><body>\n<h1>tkr.fmu</h1>\n<p>FMI 2.0 Co-Simulation FMU of tkr: a Lua protocol on the ASTM F1223-style test frame with elastic-foundation contact, or a squat of the Oxford-type knee rig (quadriceps driven by the script, an excursion or a force). Set <code>protocol</code> to a script below (or a path) and its parameters; couple through the inputs; read the channels.</p>\n<h2>Variables</h2>\n<table border=\"1\"><tr><th>name</th><th>vr</th><th>type</th><th>causality</th><th>start</th><th>unit</th><th>description</th></tr>\n",
    );
    for v in vars {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&v.name),
            v.vr,
            v.ty.xml(),
            v.causality,
            esc(v.start.as_deref().unwrap_or("")),
            esc(&v.unit),
            esc(&v.description)
        );
    }
    h.push_str("</table>\n<h2>Protocols (resources/lua)</h2>\n");
    for (name, header) in scripts {
        let _ = writeln!(h, "<h3>{}</h3><pre>{}</pre>", esc(name), esc(header));
    }
    h.push_str("</body></html>\n");
    h
}
