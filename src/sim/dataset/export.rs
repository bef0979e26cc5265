//! Writing frames out: the feature cache beside each shard (safetensors), the manifest that
//! names every tensor, resumable and sharded export, and merging the manifests of parts.

use super::*;

/// The frozen encoder for the feature cache, with the identity recorded beside its features.
pub struct FeatureEncoder {
    /// The CPU encoder.
    pub encoder: CpuEncoder,
    /// Encoder input size.
    pub size: InputSize,
    /// Identity (e.g. `standin-seed0`, or the checkpoint's hash), checked by the training side.
    pub identity: String,
}

/// The manifest written beside the shards.
#[derive(Clone, Debug, Serialize)]
pub struct Manifest {
    /// Format tag.
    pub format: &'static str,
    /// Frames written.
    pub frames: usize,
    /// Which part of the dataset this folder holds (`export_shard`; absent when whole).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// Shard files and their frame counts.
    pub shards: Vec<(String, usize)>,
    /// Frames whose egress label is a walk-end point (the rest are turn labels).
    pub with_walk_label: usize,
    /// Encoder identity of the feature cache (`None`: no cache).
    pub encoder: Option<String>,
    /// What the cache's encoder ran on (`cpu f32`, `cpu amx-bf16`, …): heads trained on a bf16
    /// cache are best run with the bf16 encoder.
    pub encoder_precision: Option<String>,
    /// Training scenes used: (family, seed).
    pub scenes: Vec<(Family, u64)>,
    /// Settings.
    pub config: DatasetConfig,
    /// Camera: width, height, fx, fy, cx, cy, height (m), pitch (rad), forward offset (m).
    pub camera: BTreeMap<&'static str, f32>,
    /// BEV grid: rows, cols, resolution, x_min, y_min.
    pub grid: BTreeMap<&'static str, f32>,
    /// Tensor names → meaning.
    pub tensors: BTreeMap<&'static str, &'static str>,
    /// Wall time (s) and frames per second of the export.
    pub wall_s: f64,
    /// See `wall_s`.
    pub frames_per_s: f64,
}

/// A finished shard of `n` frames already in `out` (and its features by the same encoder):
/// returns its count of walk-labelled frames; `None` means make it (again).
fn existing_shard(
    out: &Path,
    name: &str,
    n: usize,
    features: Option<(&str, &FeatureEncoder)>,
) -> Option<usize> {
    let bytes = std::fs::read(out.join(name)).ok()?;
    let st = safetensors::SafeTensors::deserialize(&bytes).ok()?;
    let kind = st.tensor("egress_kind").ok()?;
    if kind.shape() != [n] || st.tensor("true_clearance").is_err() {
        return None;
    }
    if let Some((fname, fe)) = features {
        let fb = std::fs::read(out.join(fname)).ok()?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&fb).ok()?;
        let m = meta.metadata().as_ref()?;
        if *m.get("encoder")? != fe.identity || *m.get("precision")? != fe.encoder.backend() {
            return None;
        }
    }
    Some(kind.data().iter().filter(|&&k| k == 0).count())
}

fn serialize(
    views: Vec<(String, TensorView<'_>)>,
    meta: std::collections::HashMap<String, String>,
    what: &str,
) -> Result<Vec<u8>> {
    safetensors::tensor::serialize(views, Some(meta)).map_err(|e| Error::Weights {
        what: what.into(),
        reason: e.to_string(),
    })
}

fn view<'a>(dt: Dtype, shape: Vec<usize>, data: &'a [u8]) -> Result<TensorView<'a>> {
    TensorView::new(dt, shape, data).map_err(|e| Error::Weights {
        what: "dataset shard".into(),
        reason: e.to_string(),
    })
}

/// Refuses an export configuration that cannot make a dataset (sizes, noise, fractions, the
/// encoder's patch grid).
fn validate_export(cfg: &DatasetConfig, features: Option<&FeatureEncoder>) -> Result<()> {
    if cfg.frames == 0 || cfg.shard_size == 0 {
        return Err(Error::config(
            "dataset",
            "frames and shard size must be > 0",
        ));
    }
    let finite_pos = |v: f32| v.is_finite() && v >= 0.0;
    if cfg.patch_grid.0 == 0
        || cfg.patch_grid.1 == 0
        || !finite_pos(cfg.lateral_sigma)
        || !finite_pos(cfg.heading_sigma)
        || !(0.0..=1.0).contains(&cfg.uniform_yaw_fraction)
        || !(0.0..=1.0).contains(&cfg.kick_prob)
        || cfg.rollout_steps > 10_000
        || !(cfg.path_length.is_finite() && cfg.path_length > 0.0)
        || !(cfg.egress_cap.is_finite() && cfg.egress_cap > 0.0)
    {
        return Err(Error::config(
            "dataset",
            "patch grid must be non-empty; noise σ ≥ 0, fractions in [0, 1], rollout ≤ 10000 \
             steps, path length and egress cap > 0, all finite",
        ));
    }
    if !cfg.store_images && features.is_none() {
        return Err(Error::config(
            "dataset",
            "without images the frames need the feature cache (an encoder)",
        ));
    }
    cfg.noise.validate()?;
    cfg.geometry.validate()?;
    if let Some(fe) = features
        && fe.size.grid(fe.encoder.weights().config.patch) != cfg.patch_grid
    {
        return Err(Error::config(
            "dataset",
            "the encoder's patch grid differs from the dataset's",
        ));
    }
    Ok(())
}

/// The feature cache file of one shard: the frozen encoder's patch tokens of every sample as
/// f16 (the samples' cached RGB is dropped as it goes).
fn feature_bytes(
    fe: &FeatureEncoder,
    samples: &mut [Sample],
    start: usize,
    (w, h): (usize, usize),
    (gh, gw): (usize, usize),
) -> Result<Vec<u8>> {
    let n = samples.len();
    let dim = fe.encoder.weights().config.dim;
    let mut tok: Vec<half::f16> = Vec::with_capacity(n * gh * gw * dim);
    for s in samples.iter_mut() {
        let e = fe.encoder.encode_rgb(&s.rgb_for_cache, w, h, fe.size)?;
        tok.extend(e.tokens.iter().map(|&v| half::f16::from_f32(v)));
        s.rgb_for_cache = Vec::new();
    }
    let views = vec![(
        "tokens".to_string(),
        view(Dtype::F16, vec![n, gh, gw, dim], bytemuck::cast_slice(&tok))?,
    )];
    let meta = [
        ("encoder".to_string(), fe.identity.clone()),
        ("precision".to_string(), fe.encoder.backend()),
        ("first_frame".to_string(), start.to_string()),
        (
            "input".to_string(),
            format!("{}x{}", fe.size.width, fe.size.height),
        ),
    ]
    .into_iter()
    .collect();
    serialize(views, meta, "feature cache")
}

/// The shard file of `samples` (frames from `start`): one tensor per field, the images only
/// with `store_images` (the manifest's `tensors` documents each).
fn shard_bytes(cfg: &DatasetConfig, samples: &[Sample], start: usize) -> Result<Vec<u8>> {
    let n = samples.len();
    let (gh, gw) = cfg.patch_grid;
    let cam = cfg.geometry.camera;
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    let mut rgb = Vec::new();
    let mut depth: Vec<u16> = Vec::new();
    let (mut pose, mut goal, mut vel, mut path) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut valid, mut cell, mut epix, mut kind) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut target, mut g_t, mut g_ray, mut cost) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut occ, mut seeds, mut fam, mut clear) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for s in samples {
        rgb.extend_from_slice(&s.rgb);
        depth.extend_from_slice(&s.depth_mm);
        pose.extend([s.pose.x, s.pose.y, s.pose.yaw]);
        goal.extend([s.goal.x, s.goal.y]);
        vel.extend(s.velocity);
        path.extend(s.path.iter().flat_map(|p| [p.x, p.y]));
        valid.push(s.path_valid as i32);
        cell.extend([s.egress_cell.0 as i32, s.egress_cell.1 as i32]);
        epix.extend([s.egress_pixel.x, s.egress_pixel.y]);
        kind.push(s.egress_kind as u8);
        target.extend_from_slice(&s.egress_target);
        g_t.extend([s.local_goal.x, s.local_goal.y]);
        g_ray.extend([s.local_goal_ray.x, s.local_goal_ray.y]);
        cost.extend_from_slice(&s.costmap);
        occ.extend_from_slice(&s.occupancy);
        clear.extend(s.true_clearance.iter().map(|&v| half::f16::from_f32(v)));
        seeds.push(s.scene_seed);
        fam.push(Family::ALL.iter().position(|f| *f == s.family).unwrap_or(0) as u8);
    }
    let b = |v: &[f32]| bytemuck::cast_slice::<f32, u8>(v).to_vec();
    let bi = |v: &[i32]| bytemuck::cast_slice::<i32, u8>(v).to_vec();
    let (rows, cols) = (
        cfg.geometry.grid.rows as usize,
        cfg.geometry.grid.cols as usize,
    );
    let mut bufs: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("pose", Dtype::F32, vec![n, 3], b(&pose)),
        ("goal", Dtype::F32, vec![n, 2], b(&goal)),
        ("velocity", Dtype::F32, vec![n, 2], b(&vel)),
        ("path", Dtype::F32, vec![n, PATH_POINTS, 2], b(&path)),
        ("path_valid", Dtype::I32, vec![n], bi(&valid)),
        ("egress_cell", Dtype::I32, vec![n, 2], bi(&cell)),
        ("egress_pixel", Dtype::F32, vec![n, 2], b(&epix)),
        ("egress_kind", Dtype::U8, vec![n], kind),
        ("egress_target", Dtype::F32, vec![n, gh, gw], b(&target)),
        ("local_goal", Dtype::F32, vec![n, 2], b(&g_t)),
        ("local_goal_ray", Dtype::F32, vec![n, 2], b(&g_ray)),
        ("occupancy", Dtype::U8, vec![n, rows, cols], occ),
        ("costmap", Dtype::F32, vec![n, rows, cols], b(&cost)),
        (
            "true_clearance",
            Dtype::F16,
            vec![n, rows, cols],
            bytemuck::cast_slice(&clear).to_vec(),
        ),
        (
            "scene_seed",
            Dtype::U64,
            vec![n],
            bytemuck::cast_slice(&seeds).to_vec(),
        ),
        ("family", Dtype::U8, vec![n], fam),
    ];
    if cfg.store_images {
        bufs.push(("rgb", Dtype::U8, vec![n, h, w, 3], rgb));
        bufs.push((
            "depth_mm",
            Dtype::U16,
            vec![n, h, w],
            bytemuck::cast_slice(&depth).to_vec(),
        ));
    }
    let views = bufs
        .iter()
        .map(|(k, dt, s, d)| view(*dt, s.clone(), d).map(|v| (k.to_string(), v)))
        .collect::<Result<Vec<_>>>()?;
    let meta = [("first_frame".to_string(), start.to_string())]
        .into_iter()
        .collect();
    serialize(views, meta, "dataset shard")
}

/// The manifest's camera: intrinsics (px) and mounting (m, rad).
fn camera_entries(cam: &crate::geometry::camera::Camera) -> BTreeMap<&'static str, f32> {
    let (i, e) = (cam.intrinsics, cam.extrinsics);
    [
        ("width", i.width as f32),
        ("height", i.height as f32),
        ("fx", i.fx),
        ("fy", i.fy),
        ("cx", i.cx),
        ("cy", i.cy),
        ("height_m", e.height),
        ("pitch_rad", e.pitch),
        ("forward_offset_m", e.forward_offset),
    ]
    .into_iter()
    .collect()
}

/// The manifest's BEV grid.
fn grid_entries(g: &crate::geometry::GridSpec) -> BTreeMap<&'static str, f32> {
    [
        ("rows", g.rows as f32),
        ("cols", g.cols as f32),
        ("resolution", g.resolution),
        ("x_min", g.x_min),
        ("y_min", g.y_min),
    ]
    .into_iter()
    .collect()
}

/// What each tensor of a shard (and of its feature cache) holds, for the manifest.
const TENSOR_DOCS: &[(&str, &str)] = &[
    ("rgb", "u8 [N,H,W,3] (only with store_images)"),
    (
        "depth_mm",
        "u16 [N,H,W] z-depth in mm, 0 = invalid (only with store_images)",
    ),
    ("pose", "f32 [N,3] world x, y (m), yaw (rad) of the robot"),
    ("goal", "f32 [N,2] episode goal, robot frame (m)"),
    (
        "velocity",
        "f32 [N,2] (v m/s, ω rad/s): the last command of the rollout",
    ),
    (
        "path",
        "f32 [N,61,2] ground-truth path from the robot (first point) to the goal, robot frame, every 0.1 m, padded",
    ),
    ("path_valid", "i32 [N] valid points of path"),
    (
        "egress_cell",
        "i32 [N,2] (row, col): arg-max of egress_target",
    ),
    (
        "egress_pixel",
        "f32 [N,2] label pixel (u, v) in the raw image",
    ),
    (
        "egress_kind",
        "u8 [N] 0 = walk-end point, 1 = turn label (no path point visible)",
    ),
    (
        "egress_target",
        "f32 [N,gh,gw] bilinear splat of egress_pixel over the patch centres (sums to 1)",
    ),
    (
        "local_goal",
        "f32 [N,2] g_t the runtime derives from egress_target (soft arg-max, ray ∩ ground, depth clamp)",
    ),
    (
        "local_goal_ray",
        "f32 [N,2] the same before the depth clamp",
    ),
    (
        "occupancy",
        "u8 [N,rows,cols] 0 unknown, 1 free, 2 occupied (runtime geometry stage)",
    ),
    (
        "costmap",
        "f32 [N,rows,cols] the runtime's C_t, row 0 = far, column 0 = left",
    ),
    (
        "true_clearance",
        "f16 [N,rows,cols] the true map's clearance (m; <= 0 inside obstacles) at each cell centre: route labels are planned on it",
    ),
    ("scene_seed", "u64 [N] training scene seed"),
    (
        "family",
        "u8 [N] 0 cluttered-easy, 1 cluttered-hard, 2 home, 3 commercial",
    ),
    (
        "tokens (features_XXXXX)",
        "f16 [N,gh,gw,384] final-norm patch tokens of the frozen encoder",
    ),
];

/// Writes `cfg.frames` frames into `out` (shards `shard_XXXXX.safetensors` + `manifest.json`,
/// and with `features` the encoder's patch tokens as f16 in `features_XXXXX.safetensors`);
/// `progress(done, total)` after each shard. Resumable: a shard (and its features, made by the
/// same encoder) already on disk is kept, not remade.
pub fn export(
    cfg: &DatasetConfig,
    out: &Path,
    features: Option<&FeatureEncoder>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest> {
    export_shard(cfg, out, features, None, progress)
}

/// [`export`] of one part of the dataset: with `shard` = `K/N` only the files
/// `shard_XXXXX` whose number is `K` mod `N` (frames keep their ids: frame `f` is the same
/// function of (seed, f) in every part), and the manifest says which part it is and lists only
/// its files, frames and scenes. [`merge_manifests`] joins the parts' manifests into the
/// unsharded export's. Each part is resumable on its own.
pub fn export_shard(
    cfg: &DatasetConfig,
    out: &Path,
    features: Option<&FeatureEncoder>,
    shard: Option<Shard>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest> {
    validate_export(cfg, features)?;
    let io = |e: std::io::Error| Error::Io {
        path: out.display().to_string(),
        source: e,
    };
    std::fs::create_dir_all(out).map_err(io)?;
    let t0 = Instant::now();
    let renderer = Renderer::new(cfg.geometry.camera);
    let spec = RobotSpec::default();
    let cam = cfg.geometry.camera;
    let (w, h) = (
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
    );
    let (gh, gw) = cfg.patch_grid;
    let lg = LocalGoal::new(&cam, cfg.geometry.grid, gh, gw);
    let mine = |si: usize| shard.is_none_or(|s| si as u32 % s.count == s.index);
    let files: Vec<(usize, usize)> = (0..cfg.frames)
        .step_by(cfg.shard_size)
        .enumerate()
        .filter(|&(si, _)| mine(si))
        .collect();
    if files.is_empty() {
        let s = shard.unwrap_or(Shard { index: 0, count: 1 });
        return Err(Error::config(
            "--shard",
            format!(
                "part {}/{} of a {}-frame dataset in files of {} has no file: use fewer parts",
                s.index, s.count, cfg.frames, cfg.shard_size
            ),
        ));
    }
    let total: usize = files
        .iter()
        .map(|&(_, start)| (start + cfg.shard_size).min(cfg.frames) - start)
        .sum();
    let mut scene_ids = std::collections::BTreeSet::new();
    let mut shards = Vec::new();
    let mut with_walk = 0;
    let mut done = 0;
    let mut cache: BTreeMap<usize, SceneData> = BTreeMap::new();
    for (si, start) in files {
        let end = (start + cfg.shard_size).min(cfg.frames);
        scene_ids.extend(start / FRAMES_PER_SCENE..=(end - 1) / FRAMES_PER_SCENE);
        let name = format!("shard_{si:05}.safetensors");
        let fname = format!("features_{si:05}.safetensors");
        if let Some(walk) = existing_shard(out, &name, end - start, features.map(|f| (&*fname, f)))
        {
            with_walk += walk;
            shards.push((name, end - start));
            done += end - start;
            progress(done, total);
            continue;
        }
        // Scenes this shard needs, built in parallel; older ones dropped.
        let need: Vec<usize> = (start / FRAMES_PER_SCENE..=(end - 1) / FRAMES_PER_SCENE)
            .filter(|k| !cache.contains_key(k))
            .collect();
        let built: Vec<(usize, SceneData)> = need
            .par_iter()
            .map(|&k| (k, build_scene(k, &spec)))
            .collect();
        cache.extend(built);
        cache.retain(|&k, _| k >= start / FRAMES_PER_SCENE);
        let mut samples: Vec<Sample> = (start..end)
            .into_par_iter()
            .map(|f| make_frame(cfg, &renderer, &cache[&(f / FRAMES_PER_SCENE)], &lg, f))
            .collect::<Result<_>>()?;
        let n = samples.len();
        // Feature cache: the frozen encoder once per frame (its GEMMs use every core), written
        // first: a shard without its features is remade on resume.
        if let Some(fe) = features {
            let bytes = feature_bytes(fe, &mut samples, start, (w, h), cfg.patch_grid)?;
            std::fs::write(out.join(&fname), bytes).map_err(io)?;
        }
        with_walk += samples
            .iter()
            .filter(|s| s.egress_kind == EgressKind::Walk)
            .count();
        let bytes = shard_bytes(cfg, &samples, start)?;
        // Atomic: a half-written shard never looks finished.
        let tmp = out.join(format!("{name}.tmp"));
        std::fs::write(&tmp, bytes).map_err(io)?;
        std::fs::rename(&tmp, out.join(&name)).map_err(io)?;
        shards.push((name, n));
        done += n;
        progress(done, total);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let manifest = Manifest {
        format: FORMAT,
        frames: total,
        shard,
        shards,
        with_walk_label: with_walk,
        encoder: features.map(|f| f.identity.clone()),
        encoder_precision: features.map(|f| f.encoder.backend()),
        scenes: scene_ids.into_iter().map(scene_of).collect(),
        config: cfg.clone(),
        camera: camera_entries(&cam),
        grid: grid_entries(&cfg.geometry.grid),
        tensors: TENSOR_DOCS.iter().copied().collect(),
        wall_s,
        frames_per_s: total as f64 / wall_s.max(1e-9),
    };
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| Error::InvalidInput {
        what: "manifest",
        reason: e.to_string(),
    })?;
    std::fs::write(out.join("manifest.json"), json).map_err(io)?;
    Ok(manifest)
}

/// The manifests (`manifest.json` as JSON values) of the parts of one `export_shard` run as the
/// unsharded export's: every file of every part, the frame and walk-label counts summed, the
/// scenes of the whole dataset, the wall time the longest part's. Refuses manifests of other
/// formats, different settings, encoders, cameras or grids, unsharded ones, parts of different
/// splits, a part given twice or a file in two parts, counts that do not add up to the dataset's
/// frames, and names the missing parts.
pub fn merge_manifests(parts: &[serde_json::Value]) -> Result<serde_json::Value> {
    use serde_json::Value;
    let refuse = |why: String| Error::config("merge", why);
    let first = parts
        .first()
        .ok_or_else(|| refuse("no dataset part given".into()))?;
    let part_of = |m: &Value| -> Result<Shard> {
        serde_json::from_value(m.get("shard").cloned().unwrap_or(Value::Null)).map_err(|_| {
            refuse("a dataset manifest without a part (export with `dataset --shard K/N`)".into())
        })
    };
    let count = part_of(first)?.count;
    let same = [
        "format",
        "config",
        "encoder",
        "encoder_precision",
        "camera",
        "grid",
        "tensors",
    ];
    let mut seen = PartSet::new(count, "dataset part");
    let mut files: BTreeMap<String, u64> = BTreeMap::new();
    let (mut frames, mut walk, mut wall) = (0u64, 0u64, 0.0f64);
    for m in parts {
        let sh = part_of(m)?;
        if let Some(k) = same.iter().find(|k| m.get(**k) != first.get(**k)) {
            return Err(refuse(format!(
                "dataset part {}/{count} differs from part {} in {k:?}",
                sh.index,
                part_of(first)?.index
            )));
        }
        seen.add(sh)?;
        let list: Vec<(String, u64)> =
            serde_json::from_value(m.get("shards").cloned().unwrap_or(Value::Null))
                .map_err(|e| refuse(format!("part {}/{count}: shards: {e}", sh.index)))?;
        for (name, n) in list {
            if files.insert(name.clone(), n).is_some() {
                return Err(refuse(format!("{name} is in two dataset parts")));
            }
            frames += n;
        }
        walk += m
            .get("with_walk_label")
            .and_then(Value::as_u64)
            .unwrap_or(0);
        wall = wall.max(m.get("wall_s").and_then(Value::as_f64).unwrap_or(0.0));
    }
    seen.finish()?;
    let want = first
        .pointer("/config/frames")
        .and_then(Value::as_u64)
        .ok_or_else(|| refuse("manifest without config.frames".into()))?;
    if frames != want {
        return Err(refuse(format!(
            "the parts hold {frames} frames, the dataset {want}"
        )));
    }
    let mut out = first.clone();
    let o = out
        .as_object_mut()
        .ok_or_else(|| refuse("a manifest is not a JSON object".into()))?;
    o.remove("shard");
    o.insert("frames".into(), frames.into());
    o.insert(
        "shards".into(),
        serde_json::to_value(files.into_iter().collect::<Vec<_>>()).unwrap_or_default(),
    );
    o.insert("with_walk_label".into(), walk.into());
    let scenes: Vec<(Family, u64)> = (0..(want as usize).div_ceil(FRAMES_PER_SCENE))
        .map(scene_of)
        .collect();
    o.insert(
        "scenes".into(),
        serde_json::to_value(scenes).unwrap_or_default(),
    );
    o.insert("wall_s".into(), wall.into());
    o.insert(
        "frames_per_s".into(),
        (frames as f64 / wall.max(1e-9)).into(),
    );
    Ok(out)
}
