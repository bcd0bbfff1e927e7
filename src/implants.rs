//! Implant model (`models/implants/*.toml`): femoral component, tibial
//! insert and optional patellar button, each parametric or from a mesh file,
//! and the spring layers on the insert (and button) that press against the
//! femoral component. Compiling a model builds every mesh, the spring layers
//! and the contact targets; the result is immutable and cheap to share.
//!
//! Schema (SI units; see models/implants/ps_medium.toml):
//! ```toml
//! name = "ps_medium"
//! description = "..."
//! [femoral]  source = "parametric" | "mesh", then the generator's or MeshSource's fields
//! [insert]   source = ...
//! [patella]  source = ...                      (optional)
//! flexion_axis = { point = [x, y, z], direction = [0, 0, 1] }   (mesh femurs; parametric ones report theirs)
//! [contact]  friction = 0.0                    (optional)
//! [[springs.insert]]  region = "medial", target_area = 1.7e-6, stiffness = 4.4e5, damping = 200.0
//! [[springs.patella]] region = "button", ...
//! ```

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;

use crate::contact::{ContactPair, ContactParams, TargetMesh};
use crate::error::{Error, Result};
use crate::geometry::implant::{FemoralParams, InsertParams, PatellaParams};
use crate::geometry::source::MeshSource;
use crate::geometry::springs::{RegionLayerSpec, SpringLayer};
use crate::geometry::Component;
use crate::math::{Pt3, Vec3};

#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case")]
enum FemoralSpec {
    Mesh(MeshSource),
    Parametric(FemoralParams),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case")]
enum InsertSpec {
    Mesh(MeshSource),
    Parametric(InsertParams),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case")]
enum PatellaSpec {
    Mesh(MeshSource),
    Parametric(PatellaParams),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisSpec {
    point: [f64; 3],
    direction: [f64; 3],
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpringsSpec {
    insert: Vec<RegionLayerSpec>,
    #[serde(default)]
    patella: Vec<RegionLayerSpec>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ImplantFile {
    /// Defaults to the file stem.
    #[serde(default)]
    name: String,
    #[serde(default)]
    description: String,
    femoral: FemoralSpec,
    insert: InsertSpec,
    patella: Option<PatellaSpec>,
    flexion_axis: Option<AxisSpec>,
    #[serde(default)]
    contact: ContactParams,
    springs: SpringsSpec,
}

/// A compiled implant model.
pub struct Implant {
    pub name: String,
    pub description: String,
    /// The model file it came from.
    pub source: PathBuf,
    /// Femoral component (tkr implant frame, 0 deg flexion).
    pub femoral: Component,
    pub insert: Component,
    pub patella: Option<Component>,
    /// Point and unit direction of the flexion axis in the femoral frame;
    /// flexion is a positive rotation about it.
    pub flexion_axis: (Pt3, Vec3),
    /// Insert springs against the femoral component.
    pub tibiofemoral: ContactPair,
    /// Patellar-button springs against the femoral component.
    pub patellofemoral: Option<ContactPair>,
    /// Every file it was compiled from (its model file, then the meshes it
    /// names), with the digests of the bytes read: what a result on this
    /// implant depends on besides the engine (sweep records).
    pub inputs: Vec<crate::provenance::InputFile>,
}

impl Implant {
    /// Load and compile a model file.
    pub fn load(path: &Path) -> Result<Implant> {
        let mut inputs = Vec::new();
        let text = crate::provenance::read_input_text(path, &mut inputs)?;
        Implant::compile(&text, path, inputs)
    }

    /// Compile a model from TOML text; `path` names it in errors and anchors
    /// relative mesh paths. Its `inputs` are the mesh files it reads.
    pub fn from_toml(text: &str, path: &Path) -> Result<Implant> {
        Implant::compile(text, path, Vec::new())
    }

    /// [`Implant::from_toml`], with `inputs` the files read so far (the
    /// model file); the meshes are added as they are read.
    fn compile(
        text: &str,
        path: &Path,
        mut inputs: Vec<crate::provenance::InputFile>,
    ) -> Result<Implant> {
        let file = path.display().to_string();
        let spec: ImplantFile = toml::from_str(text).map_err(|e| Error::Model {
            file: file.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let mut spec = spec;
        if spec.name.is_empty() {
            spec.name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let ctx = |part: &str| format!("{file}: [{part}]");
        let (femoral, axis) = match &spec.femoral {
            FemoralSpec::Mesh(m) => (
                m.build_traced(base, &ctx("femoral"), "femoral", &mut inputs)?,
                None,
            ),
            FemoralSpec::Parametric(p) => (
                p.generate(&format!("{}/femoral", spec.name))
                    .map_err(|e| e.context(ctx("femoral")))?,
                Some(p.flexion_axis()),
            ),
        };
        let insert = match &spec.insert {
            InsertSpec::Mesh(m) => m.build_traced(base, &ctx("insert"), "insert", &mut inputs)?,
            InsertSpec::Parametric(p) => p
                .generate(&format!("{}/insert", spec.name))
                .map_err(|e| e.context(ctx("insert")))?,
        };
        let patella = match &spec.patella {
            None => None,
            Some(PatellaSpec::Mesh(m)) => {
                Some(m.build_traced(base, &ctx("patella"), "button", &mut inputs)?)
            }
            Some(PatellaSpec::Parametric(p)) => Some(
                p.generate(&format!("{}/patella", spec.name))
                    .map_err(|e| e.context(ctx("patella")))?,
            ),
        };
        let flexion_axis = match (&spec.flexion_axis, axis) {
            (Some(a), _) => {
                let d = Vec3::from(a.direction);
                let n = d.norm();
                if !(n.is_finite() && n > 0.0) || a.point.iter().any(|x| !x.is_finite()) {
                    return Err(Error::parameter(
                        &file,
                        "flexion_axis",
                        format!("{:?}", a.direction),
                        "a finite point and a non-zero direction",
                    ));
                }
                (Pt3::from(a.point), d / n)
            }
            (None, Some(axis)) => axis,
            (None, None) => (Pt3::origin(), Vec3::z()),
        };
        spec.contact.validate(&format!("{file}: [contact]"))?;
        // Spring layers first: bad layer parameters fail before the costly
        // target preparation.
        let layer = SpringLayer::build(
            &insert,
            &spec.springs.insert,
            &format!("{file}: [springs.insert]"),
        )?;
        let patella_layer = match (&patella, spec.springs.patella.is_empty()) {
            (Some(p), false) => Some(SpringLayer::build(
                p,
                &spec.springs.patella,
                &format!("{file}: [springs.patella]"),
            )?),
            (None, false) => {
                return Err(Error::parameter(
                    &file,
                    "springs.patella",
                    "given",
                    "a [patella] table for the patellar springs",
                ))
            }
            _ => None,
        };
        let target = Arc::new(TargetMesh::new(femoral.mesh.clone())?);
        let tibiofemoral = ContactPair::new(layer, target.clone(), spec.contact)?;
        let patellofemoral = match patella_layer {
            Some(l) => Some(ContactPair::new(l, target, spec.contact)?),
            None => None,
        };
        Ok(Implant {
            name: spec.name,
            description: spec.description,
            source: path.to_path_buf(),
            femoral,
            insert,
            patella,
            flexion_axis,
            tibiofemoral,
            patellofemoral,
            inputs,
        })
    }
}

/// Folder of the built-in models (`models/` of the source tree, or
/// `$TKR_MODELS`).
pub fn models_dir() -> PathBuf {
    std::env::var_os("TKR_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// Resolve an implant name (`ps_medium`) or a path to a model file.
pub fn resolve_implant(name_or_path: &str) -> Result<PathBuf> {
    resolve_implant_in(&models_dir(), name_or_path)
}

/// [`resolve_implant`] against the models folder `models` (e.g. the FMU's
/// `resources/models`): a bare name is `models/implants/<name>.toml`, a
/// path is taken as it is.
pub fn resolve_implant_in(models: &Path, name_or_path: &str) -> Result<PathBuf> {
    resolve_model_in(models, "implants", "implant", name_or_path)
}

/// A model file by name in `models/<kind>/` (`<name>.toml`), or a path
/// taken as it is; an unknown name is an error listing the known ones.
/// `what` names the kind in the message ("implant", "ligament").
pub fn resolve_model_in(
    models: &Path,
    kind: &str,
    what: &str,
    name_or_path: &str,
) -> Result<PathBuf> {
    let p = Path::new(name_or_path);
    if p.extension().is_some() || p.components().count() > 1 {
        return Ok(p.to_path_buf());
    }
    let dir = models.join(kind);
    let candidate = dir.join(format!("{name_or_path}.toml"));
    if candidate.exists() {
        return Ok(candidate);
    }
    let known = list_models_in(models, kind);
    Err(Error::parameter(
        what,
        "name",
        name_or_path,
        format!(
            "one of {known:?} (in {}) or a path to a .toml model file",
            dir.display()
        ),
    ))
}

/// Names of the built-in implant models.
pub fn list_implants() -> Vec<String> {
    list_implants_in(&models_dir())
}

/// Names of the implant models in `models/implants`.
pub fn list_implants_in(models: &Path) -> Vec<String> {
    list_models_in(models, "implants")
}

/// Names (file stems) of the `.toml` model files in `models/<kind>`, sorted.
pub fn list_models_in(models: &Path, kind: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(models.join(kind))
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter_map(|e| {
                    let p = e.path();
                    (p.extension()? == "toml")
                        .then(|| p.file_stem().map(|s| s.to_string_lossy().into_owned()))?
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}
