//! Animated glTF 2.0 binary (`.glb`, Khronos glTF 2.0 spec sections 4.4
//! "GLB file format" and 5.x): one node per display mesh, moved by one
//! animation with a LINEAR `translation` and `rotation` channel per node
//! sampled at the kept frames (time from 0 at the first frame, s). Core
//! glTF cannot animate vertex colours, so each contact mesh carries static
//! `COLOR_0`: the pressure of the kept frame with the largest total pressure
//! (its time is in `asset.extras`); other meshes their plain colour. Force
//! lines are not exported (their end points move independently; core glTF
//! would need one node per end). Units: metres (glTF's own), +Y up.

use crate::error::{Error, Result};
use crate::view::html::colormap;
use crate::view::json::Json;
use crate::view::scene::{Scene, SceneMesh};

const MAGIC: u32 = 0x4654_6C67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const FLOAT: f64 = 5126.0;
const UNSIGNED_INT: f64 = 5125.0;
const ARRAY_BUFFER: f64 = 34962.0;
const ELEMENT_ARRAY_BUFFER: f64 = 34963.0;

struct Builder {
    bin: Vec<u8>,
    views: Vec<Json>,
    accessors: Vec<Json>,
}

impl Builder {
    /// A buffer view and accessor over `data` (f32 with `comps` per
    /// element, or u32 indices); min/max for positions and times.
    fn f32_accessor(
        &mut self,
        data: &[f32],
        comps: usize,
        ty: &str,
        target: Option<f64>,
        bounds: bool,
    ) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        for x in data {
            self.bin.extend_from_slice(&x.to_le_bytes());
        }
        let mut view = vec![
            ("buffer", Json::num(0)),
            ("byteOffset", Json::num(offset as f64)),
            ("byteLength", Json::num((4 * data.len()) as f64)),
        ];
        if let Some(t) = target {
            view.push(("target", Json::num(t)));
        }
        self.views.push(Json::obj(view));
        let mut acc = vec![
            ("bufferView", Json::num((self.views.len() - 1) as f64)),
            ("componentType", Json::num(FLOAT)),
            ("count", Json::num((data.len() / comps) as f64)),
            ("type", Json::str(ty)),
        ];
        if bounds {
            let mut lo = vec![f64::INFINITY; comps];
            let mut hi = vec![f64::NEG_INFINITY; comps];
            for e in data.chunks(comps) {
                for k in 0..comps {
                    lo[k] = lo[k].min(e[k] as f64);
                    hi[k] = hi[k].max(e[k] as f64);
                }
            }
            acc.push(("min", Json::nums(lo)));
            acc.push(("max", Json::nums(hi)));
        }
        self.accessors.push(Json::obj(acc));
        self.accessors.len() - 1
    }

    fn index_accessor(&mut self, data: &[u32]) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        for x in data {
            self.bin.extend_from_slice(&x.to_le_bytes());
        }
        self.views.push(Json::obj(vec![
            ("buffer", Json::num(0)),
            ("byteOffset", Json::num(offset as f64)),
            ("byteLength", Json::num((4 * data.len()) as f64)),
            ("target", Json::num(ELEMENT_ARRAY_BUFFER)),
        ]));
        self.accessors.push(Json::obj(vec![
            ("bufferView", Json::num((self.views.len() - 1) as f64)),
            ("componentType", Json::num(UNSIGNED_INT)),
            ("count", Json::num(data.len() as f64)),
            ("type", Json::str("SCALAR")),
        ]));
        self.accessors.len() - 1
    }
}

/// The glTF arrays filled mesh by mesh: one mesh, node and material per
/// display mesh, two animation channels and samplers each.
#[derive(Default)]
struct SceneParts {
    meshes: Vec<Json>,
    nodes: Vec<Json>,
    materials: Vec<Json>,
    channels: Vec<Json>,
    samplers: Vec<Json>,
}

/// The glb of `scene`.
pub fn scene_glb(scene: &Scene) -> Result<Vec<u8>> {
    let mut b = Builder {
        bin: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };
    let times = frame_times(scene)?;
    let peak = scene.peak_frame();
    let time_acc = b.f32_accessor(&times, 1, "SCALAR", None, true);
    let mut parts = SceneParts::default();
    for (mi, m) in scene.meshes.iter().enumerate() {
        add_mesh(&mut b, &mut parts, scene, mi, m, peak);
        add_node(&mut b, &mut parts, scene, mi, m, time_acc);
    }
    while b.bin.len() % 4 != 0 {
        b.bin.push(0);
    }
    let doc = Json::obj(vec![
        ("asset", asset_json(scene, peak)),
        ("scene", Json::num(0)),
        (
            "scenes",
            Json::Arr(vec![Json::obj(vec![(
                "nodes",
                Json::nums((0..parts.nodes.len()).map(|i| i as f64)),
            )])]),
        ),
        ("nodes", Json::Arr(parts.nodes)),
        ("meshes", Json::Arr(parts.meshes)),
        ("materials", Json::Arr(parts.materials)),
        (
            "animations",
            Json::Arr(vec![Json::obj(vec![
                ("name", Json::str("replay")),
                ("channels", Json::Arr(parts.channels)),
                ("samplers", Json::Arr(parts.samplers)),
            ])]),
        ),
        ("accessors", Json::Arr(b.accessors)),
        ("bufferViews", Json::Arr(b.views)),
        (
            "buffers",
            Json::Arr(vec![Json::obj(vec![(
                "byteLength",
                Json::num(b.bin.len() as f64),
            )])]),
        ),
    ]);
    glb_bytes(&doc, &b.bin)
}

/// Time of each kept frame from the first, s; an error unless they increase
/// strictly.
fn frame_times(scene: &Scene) -> Result<Vec<f32>> {
    let t0 = scene.replay.frames[scene.frames[0]].t;
    let times: Vec<f32> = scene
        .frames
        .iter()
        .map(|&i| (scene.replay.frames[i].t - t0) as f32)
        .collect();
    if times.windows(2).any(|w| w[1] <= w[0]) {
        return Err(Error::numerical(
            "glb export",
            "frame times do not increase strictly (glTF animation inputs must)",
        ));
    }
    Ok(times)
}

/// Mesh `mi`'s vertices, colours (pressure at frame `peak` on contact
/// meshes) and triangles, its material and its glTF mesh.
fn add_mesh(
    b: &mut Builder,
    parts: &mut SceneParts,
    scene: &Scene,
    mi: usize,
    m: &SceneMesh,
    peak: usize,
) {
    let pos: Vec<f32> = m
        .mesh
        .positions
        .iter()
        .flatten()
        .map(|&x| x as f32)
        .collect();
    let idx: Vec<u32> = m.mesh.triangles.iter().flatten().copied().collect();
    let pressure = scene.vertex_pressure(m, peak);
    let top = m.contact.map(|c| scene.pressure_max[c]).unwrap_or(0.0);
    let colours: Vec<f32> = (0..m.mesh.positions.len())
        .flat_map(|v| match pressure.get(v) {
            Some(&p) if p > 0.0 && top > 0.0 => colormap(p / top).to_vec(),
            _ => m.colour.to_vec(),
        })
        .collect();
    let pa = b.f32_accessor(&pos, 3, "VEC3", Some(ARRAY_BUFFER), true);
    let ca = b.f32_accessor(&colours, 3, "VEC3", Some(ARRAY_BUFFER), false);
    let ia = b.index_accessor(&idx);
    let alpha = if m.translucent { 0.45 } else { 1.0 };
    let mut mat = vec![
        ("name", Json::str(m.name.clone())),
        (
            "pbrMetallicRoughness",
            Json::obj(vec![
                ("baseColorFactor", Json::nums([1.0, 1.0, 1.0, alpha])),
                ("metallicFactor", Json::num(0.0)),
                ("roughnessFactor", Json::num(0.7)),
            ]),
        ),
        ("doubleSided", Json::Bool(true)),
    ];
    if m.translucent {
        mat.push(("alphaMode", Json::str("BLEND")));
    }
    parts.materials.push(Json::obj(mat));
    parts.meshes.push(Json::obj(vec![
        ("name", Json::str(m.name.clone())),
        (
            "primitives",
            Json::Arr(vec![Json::obj(vec![
                (
                    "attributes",
                    Json::obj(vec![
                        ("POSITION", Json::num(pa as f64)),
                        ("COLOR_0", Json::num(ca as f64)),
                    ]),
                ),
                ("indices", Json::num(ia as f64)),
                ("material", Json::num(mi as f64)),
                ("mode", Json::num(4)),
            ])]),
        ),
    ]));
}

/// Mesh `mi`'s node, posed as at the first frame, and its translation and
/// rotation channels over the kept frames (inputs: accessor `time_acc`).
fn add_node(
    b: &mut Builder,
    parts: &mut SceneParts,
    scene: &Scene,
    mi: usize,
    m: &SceneMesh,
    time_acc: usize,
) {
    let k_frames = scene.frames.len();
    let p0 = scene.pose(m, 0);
    let tr: Vec<f32> = (0..k_frames)
        .flat_map(|k| {
            let t = scene.pose(m, k).translation.vector;
            [t.x as f32, t.y as f32, t.z as f32]
        })
        .collect();
    let rot: Vec<f32> = (0..k_frames)
        .flat_map(|k| {
            let q = scene.pose(m, k).rotation.quaternion().coords;
            [q.x as f32, q.y as f32, q.z as f32, q.w as f32]
        })
        .collect();
    let ta = b.f32_accessor(&tr, 3, "VEC3", None, false);
    let ra = b.f32_accessor(&rot, 4, "VEC4", None, false);
    let q0 = p0.rotation.quaternion().coords;
    let t0v = p0.translation.vector;
    parts.nodes.push(Json::obj(vec![
        ("name", Json::str(m.name.clone())),
        ("mesh", Json::num(mi as f64)),
        ("translation", Json::nums([t0v.x, t0v.y, t0v.z])),
        ("rotation", Json::nums([q0.x, q0.y, q0.z, q0.w])),
    ]));
    for (path, acc) in [("translation", ta), ("rotation", ra)] {
        parts.samplers.push(Json::obj(vec![
            ("input", Json::num(time_acc as f64)),
            ("output", Json::num(acc as f64)),
            ("interpolation", Json::str("LINEAR")),
        ]));
        parts.channels.push(Json::obj(vec![
            ("sampler", Json::num((parts.samplers.len() - 1) as f64)),
            (
                "target",
                Json::obj(vec![
                    ("node", Json::num(mi as f64)),
                    ("path", Json::str(path)),
                ]),
            ),
        ]));
    }
}

/// The `asset` object: version, generator and, in `extras`, the title, the
/// peak frame's time and each contact's pressure-scale top.
fn asset_json(scene: &Scene, peak: usize) -> Json {
    let h = &scene.replay.header;
    Json::obj(vec![
        ("version", Json::str("2.0")),
        ("generator", Json::str("tkr view (docs/viewer.md)")),
        (
            "extras",
            Json::obj(vec![
                ("title", Json::str(h.title.clone())),
                (
                    "colours",
                    Json::str("COLOR_0 of contact meshes: pressure at the peak frame"),
                ),
                (
                    "peak_time_s",
                    Json::num(scene.replay.frames[scene.frames[peak]].t),
                ),
                (
                    "pressure_scale_top_pa",
                    Json::Obj(
                        scene
                            .replay
                            .header
                            .contacts
                            .iter()
                            .zip(&scene.pressure_max)
                            .map(|(c, p)| (c.name.clone(), Json::num(*p)))
                            .collect(),
                    ),
                ),
            ]),
        ),
    ])
}

/// The glb container: header, JSON chunk (`doc`, space padded) and BIN chunk
/// (`bin`, already 4-byte aligned).
fn glb_bytes(doc: &Json, bin: &[u8]) -> Result<Vec<u8>> {
    let mut json = doc.to_string().into_bytes();
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let total32 = u32::try_from(total).map_err(|_| {
        Error::numerical(
            "glb export",
            format!("{total} bytes exceed the 4 GiB of a glb"),
        )
    })?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&MAGIC.to_le_bytes());
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    out.extend_from_slice(bin);
    Ok(out)
}

/// A glb split into its JSON document and BIN chunk, with the header and
/// chunk lengths checked (for tests and for tools reading what tkr wrote).
pub fn read_glb(bytes: &[u8], what: &str) -> Result<(Json, Vec<u8>)> {
    let err = |at: usize, m: &str| Error::format(what, format!("byte {at}"), m);
    let u32_at = |at: usize| -> Result<u32> {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| err(at, "file ends inside the header"))
    };
    if u32_at(0)? != MAGIC {
        return Err(err(0, "not a glb (magic is not 'glTF')"));
    }
    if u32_at(4)? != 2 {
        return Err(err(4, "glb version is not 2"));
    }
    if u32_at(8)? as usize != bytes.len() {
        return Err(err(8, "header length differs from the file length"));
    }
    let jlen = u32_at(12)? as usize;
    if u32_at(16)? != CHUNK_JSON || jlen % 4 != 0 {
        return Err(err(16, "first chunk is not a 4-byte aligned JSON chunk"));
    }
    let json = bytes
        .get(20..20 + jlen)
        .ok_or_else(|| err(20, "JSON chunk truncated"))?;
    let at = 20 + jlen;
    let blen = u32_at(at)? as usize;
    if u32_at(at + 4)? != CHUNK_BIN {
        return Err(err(at + 4, "second chunk is not BIN"));
    }
    let bin = bytes
        .get(at + 8..at + 8 + blen)
        .ok_or_else(|| err(at + 8, "BIN chunk truncated"))?;
    if at + 8 + blen != bytes.len() {
        return Err(err(at + 8 + blen, "bytes after the BIN chunk"));
    }
    let text = std::str::from_utf8(json).map_err(|_| err(20, "JSON chunk is not UTF-8"))?;
    Ok((crate::view::json::parse(text, what)?, bin.to_vec()))
}
