//! Encoder weights: loading the public checkpoint layouts and writing stand-in weights.
//!
//! Layouts (detected from the keys):
//! - **Hugging Face** `Depth-Anything-V2-Small-hf/model.safetensors`: `backbone.embeddings.*`,
//!   `backbone.encoder.layer.N.*` (separate query/key/value), `backbone.layernorm.*`;
//! - **bare `Dinov2Model`**: the same without `backbone.` (transformers 5's renamed projections
//!   `attention.{q,k,v,o}_proj` are accepted too);
//! - **original** `depth_anything_v2_vits.pth` converted to safetensors
//!   (`tools/convert_pth_to_safetensors.py`): `pretrained.*` with a fused `qkv`.
//!
//! Tensors may be f32, f16 or bf16; all are converted to f32. Every tensor the model needs is
//! checked for presence and shape and a failure names it. Other tensors (depth head, mask token)
//! are ignored.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::encoder::EncoderConfig;
use crate::error::{Error, Result};

/// Key layout of a checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Hugging Face names under `backbone.` (Depth Anything V2 HF checkpoint).
    HfBackbone,
    /// Hugging Face names without prefix (a bare `Dinov2Model`).
    HfBare,
    /// Original Depth Anything V2 names under `pretrained.` (fused qkv).
    Original,
}

/// One transformer block, PyTorch layouts (`Linear` weights are `out × in`).
#[derive(Clone, Debug, PartialEq)]
pub struct BlockWeights {
    /// LayerNorm 1 weight.
    pub norm1_w: Vec<f32>,
    /// LayerNorm 1 bias.
    pub norm1_b: Vec<f32>,
    /// Fused qkv weight, `3·dim × dim` (rows: q, then k, then v).
    pub qkv_w: Vec<f32>,
    /// Fused qkv bias, `3·dim`.
    pub qkv_b: Vec<f32>,
    /// Attention output projection, `dim × dim`.
    pub proj_w: Vec<f32>,
    /// Its bias.
    pub proj_b: Vec<f32>,
    /// LayerScale 1.
    pub ls1: Vec<f32>,
    /// LayerNorm 2 weight.
    pub norm2_w: Vec<f32>,
    /// LayerNorm 2 bias.
    pub norm2_b: Vec<f32>,
    /// MLP fc1, `hidden × dim`.
    pub fc1_w: Vec<f32>,
    /// Its bias.
    pub fc1_b: Vec<f32>,
    /// MLP fc2, `dim × hidden`.
    pub fc2_w: Vec<f32>,
    /// Its bias.
    pub fc2_b: Vec<f32>,
    /// LayerScale 2.
    pub ls2: Vec<f32>,
}

/// All encoder weights in f32, PyTorch layouts.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderWeights {
    /// The architecture they belong to.
    pub config: EncoderConfig,
    /// CLS token, `dim`.
    pub cls: Vec<f32>,
    /// Position embeddings, `(1 + G²) × dim`.
    pub pos: Vec<f32>,
    /// Patch embedding conv weight, `dim × 3 × P × P`.
    pub patch_w: Vec<f32>,
    /// Its bias.
    pub patch_b: Vec<f32>,
    /// Blocks.
    pub blocks: Vec<BlockWeights>,
    /// Final LayerNorm weight.
    pub norm_w: Vec<f32>,
    /// Final LayerNorm bias.
    pub norm_b: Vec<f32>,
}

/// Refuses a tensor with a NaN or infinite value, naming it and the first such value.
pub(crate) fn check_finite(name: String, v: &[f32]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(Error::Weights {
            what: name,
            reason: format!("value {i} is {} (weights must be finite)", v[i]),
        }),
        None => Ok(()),
    }
}

/// A tensor's values as f32 (f32, f16 and bf16 are converted; other dtypes are refused).
pub(crate) fn to_f32(name: &str, t: &TensorView<'_>) -> Result<Vec<f32>> {
    let d = t.data();
    Ok(match t.dtype() {
        Dtype::F32 => d
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Dtype::F16 => d
            .chunks_exact(2)
            .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
            .collect(),
        Dtype::BF16 => d
            .chunks_exact(2)
            .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
            .collect(),
        other => {
            return Err(Error::TensorDtype {
                name: name.to_string(),
                dtype: format!("{other:?}"),
            });
        }
    })
}

struct Reader<'a> {
    st: SafeTensors<'a>,
}

impl Reader<'_> {
    /// Which checkpoint layout the file's names follow (by the class token's name).
    fn layout(&self) -> Result<Layout> {
        if self.has("pretrained.cls_token") {
            Ok(Layout::Original)
        } else if self.has("backbone.embeddings.cls_token") {
            Ok(Layout::HfBackbone)
        } else if self.has("embeddings.cls_token") {
            Ok(Layout::HfBare)
        } else {
            let mut names: Vec<String> = self
                .st
                .names()
                .into_iter()
                .take(5)
                .map(String::from)
                .collect();
            names.sort();
            Err(Error::Weights {
                what: "safetensors".into(),
                reason: format!(
                    "unknown layout: no pretrained.cls_token, backbone.embeddings.cls_token or \
                     embeddings.cls_token (first keys: {names:?})"
                ),
            })
        }
    }

    fn has(&self, name: &str) -> bool {
        self.st.tensor(name).is_ok()
    }

    /// First of `names` present, checked against `shape`.
    fn get(&self, names: &[String], shape: &[usize]) -> Result<Vec<f32>> {
        let Some((name, t)) = names
            .iter()
            .find_map(|n| self.st.tensor(n).ok().map(|t| (n, t)))
        else {
            return Err(Error::MissingTensor {
                name: names.join(" or "),
            });
        };
        // Leading singleton dims (cls_token [1,1,D], pos_embed [1,N,D]) are accepted.
        let got: Vec<usize> = t.shape().to_vec();
        let squeezed: Vec<usize> = got.iter().copied().skip_while(|&d| d == 1).collect();
        let want: Vec<usize> = shape.iter().copied().skip_while(|&d| d == 1).collect();
        if squeezed != want {
            return Err(Error::TensorShape {
                name: name.clone(),
                expected: shape.to_vec(),
                got,
            });
        }
        to_f32(name, &t)
    }
}

/// A block's attention tensors, read by each layout in its own way (fused or split qkv).
struct Attn {
    qkv_w: Vec<f32>,
    qkv_b: Vec<f32>,
    proj_w: Vec<f32>,
    proj_b: Vec<f32>,
}

/// The rest of a block, named alike in every layout but for the layer scales (`ls`); `b` makes a
/// block tensor's candidate names.
fn block_weights(
    r: &Reader<'_>,
    b: &dyn Fn(&str) -> Vec<String>,
    c: &EncoderConfig,
    attn: Attn,
    ls: [&str; 2],
) -> Result<BlockWeights> {
    let (d, h) = (c.dim, c.mlp_hidden);
    Ok(BlockWeights {
        norm1_w: r.get(&b("norm1.weight"), &[d])?,
        norm1_b: r.get(&b("norm1.bias"), &[d])?,
        qkv_w: attn.qkv_w,
        qkv_b: attn.qkv_b,
        proj_w: attn.proj_w,
        proj_b: attn.proj_b,
        ls1: r.get(&b(ls[0]), &[d])?,
        norm2_w: r.get(&b("norm2.weight"), &[d])?,
        norm2_b: r.get(&b("norm2.bias"), &[d])?,
        fc1_w: r.get(&b("mlp.fc1.weight"), &[h, d])?,
        fc1_b: r.get(&b("mlp.fc1.bias"), &[h])?,
        fc2_w: r.get(&b("mlp.fc2.weight"), &[d, h])?,
        fc2_b: r.get(&b("mlp.fc2.bias"), &[d])?,
        ls2: r.get(&b(ls[1]), &[d])?,
    })
}

fn one(s: String) -> Vec<String> {
    vec![s]
}

/// Identity of the seeded stand-in encoder with `seed`, as heads trained on it record it.
pub fn standin_identity(seed: u64) -> String {
    format!("standin-vits14-seed{seed}")
}

/// Identity of an encoder checkpoint file: the FNV-1a 64 hash of its bytes (`fnv64-…`).
pub fn file_identity(path: impl AsRef<Path>) -> Result<String> {
    let p = path.as_ref();
    let bytes = crate::error::read_regular(p)?;
    let h = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    });
    Ok(format!("fnv64-{h:016x}"))
}

impl EncoderWeights {
    /// Checks the weights as a whole against their config: the config itself, the number of
    /// blocks, every tensor's length and every value finite. Every loader and both encoder
    /// backends call it, so inconsistent weights (e.g. built by hand, the fields are public) are
    /// refused with the tensor's name instead of panicking in a GEMM or encoding to NaN.
    pub fn validate(&self) -> Result<()> {
        let c = &self.config;
        c.validate()?;
        if self.blocks.len() != c.depth {
            return Err(Error::Weights {
                what: "encoder".into(),
                reason: format!("{} blocks, the config says {}", self.blocks.len(), c.depth),
            });
        }
        let (d, h, p, g) = (c.dim, c.mlp_hidden, c.patch, c.pos_grid);
        let check = |name: String, v: &[f32], shape: &[usize]| -> Result<()> {
            let n: usize = shape.iter().product();
            if v.len() != n {
                return Err(Error::TensorShape {
                    name,
                    expected: shape.to_vec(),
                    got: vec![v.len()],
                });
            }
            check_finite(name, v)
        };
        check("cls".into(), &self.cls, &[d])?;
        check("pos".into(), &self.pos, &[1 + g * g, d])?;
        check("patch_w".into(), &self.patch_w, &[d, 3, p, p])?;
        check("patch_b".into(), &self.patch_b, &[d])?;
        check("norm_w".into(), &self.norm_w, &[d])?;
        check("norm_b".into(), &self.norm_b, &[d])?;
        for (i, b) in self.blocks.iter().enumerate() {
            let n = |s: &str| format!("blocks.{i}.{s}");
            check(n("norm1_w"), &b.norm1_w, &[d])?;
            check(n("norm1_b"), &b.norm1_b, &[d])?;
            check(n("qkv_w"), &b.qkv_w, &[3 * d, d])?;
            check(n("qkv_b"), &b.qkv_b, &[3 * d])?;
            check(n("proj_w"), &b.proj_w, &[d, d])?;
            check(n("proj_b"), &b.proj_b, &[d])?;
            check(n("ls1"), &b.ls1, &[d])?;
            check(n("norm2_w"), &b.norm2_w, &[d])?;
            check(n("norm2_b"), &b.norm2_b, &[d])?;
            check(n("fc1_w"), &b.fc1_w, &[h, d])?;
            check(n("fc1_b"), &b.fc1_b, &[h])?;
            check(n("fc2_w"), &b.fc2_w, &[d, h])?;
            check(n("fc2_b"), &b.fc2_b, &[d])?;
            check(n("ls2"), &b.ls2, &[d])?;
        }
        Ok(())
    }

    /// The checkpoint at `path`, or the seed-0 stand-in without one, with its identity
    /// ([`file_identity`] / [`standin_identity`]) — what heads record and are checked against.
    pub fn load_or_standin(path: Option<&Path>, config: &EncoderConfig) -> Result<(Self, String)> {
        Ok(match path {
            Some(p) => (Self::load(p, config)?, file_identity(p)?),
            None => (Self::standin(config, 0)?, standin_identity(0)),
        })
    }

    /// Loads a safetensors file (memory-mapped).
    pub fn load(path: impl AsRef<Path>, config: &EncoderConfig) -> Result<Self> {
        let path = path.as_ref();
        // Mapping a directory fails with ENODEV and opening a FIFO blocks: say what is wrong.
        let file = crate::error::open_regular(path).map_err(|e| match e {
            Error::Io { path, source } if source.kind() == std::io::ErrorKind::InvalidInput => {
                Error::Weights {
                    what: path,
                    reason: format!("{source}: expected a .safetensors file"),
                }
            }
            e => e,
        })?;
        // SAFETY: the map is read-only and dropped before returning; a file truncated by another
        // process while mapped is outside what this loader defends against.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        Self::from_bytes(&map, config).map_err(|e| match e {
            Error::Weights { what, reason } => Error::Weights {
                what: path.display().to_string(),
                reason: if what == "safetensors" {
                    reason
                } else {
                    format!("{what}: {reason}")
                },
            },
            e => e,
        })
    }

    /// Parses safetensors bytes. Returns the weights and the detected layout.
    pub fn from_bytes(bytes: &[u8], config: &EncoderConfig) -> Result<Self> {
        Ok(Self::from_bytes_with_layout(bytes, config)?.0)
    }

    /// [`EncoderWeights::from_bytes`] that also reports the layout it found.
    pub fn from_bytes_with_layout(bytes: &[u8], config: &EncoderConfig) -> Result<(Self, Layout)> {
        config.validate()?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| Error::Weights {
            what: "safetensors".into(),
            reason: e.to_string(),
        })?;
        let r = Reader { st };
        let layout = r.layout()?;
        let w = match layout {
            Layout::Original => Self::read_original(&r, config)?,
            Layout::HfBackbone => Self::read_hf(&r, config, "backbone.")?,
            Layout::HfBare => Self::read_hf(&r, config, "")?,
        };
        w.validate()?;
        Ok((w, layout))
    }

    /// The original Depth Anything V2 names (`pretrained.*`, one fused qkv).
    fn read_original(r: &Reader<'_>, c: &EncoderConfig) -> Result<Self> {
        let (d, p, g) = (c.dim, c.patch, c.pos_grid);
        let k = |s: &str| one(format!("pretrained.{s}"));
        let blocks = (0..c.depth)
            .map(|i| {
                let b = |s: &str| one(format!("pretrained.blocks.{i}.{s}"));
                let attn = Attn {
                    qkv_w: r.get(&b("attn.qkv.weight"), &[3 * d, d])?,
                    qkv_b: r.get(&b("attn.qkv.bias"), &[3 * d])?,
                    proj_w: r.get(&b("attn.proj.weight"), &[d, d])?,
                    proj_b: r.get(&b("attn.proj.bias"), &[d])?,
                };
                block_weights(r, &b, c, attn, ["ls1.gamma", "ls2.gamma"])
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            config: c.clone(),
            cls: r.get(&k("cls_token"), &[1, 1, d])?,
            pos: r.get(&k("pos_embed"), &[1, 1 + g * g, d])?,
            patch_w: r.get(&k("patch_embed.proj.weight"), &[d, 3, p, p])?,
            patch_b: r.get(&k("patch_embed.proj.bias"), &[d])?,
            blocks,
            norm_w: r.get(&k("norm.weight"), &[d])?,
            norm_b: r.get(&k("norm.bias"), &[d])?,
        })
    }

    /// transformers' Dinov2 names under `pre` (q, k and v apart, concatenated here into qkv;
    /// either generation of the attention's names).
    fn read_hf(r: &Reader<'_>, c: &EncoderConfig, pre: &str) -> Result<Self> {
        let (d, p, g) = (c.dim, c.patch, c.pos_grid);
        let k = |s: &str| one(format!("{pre}{s}"));
        let blocks = (0..c.depth)
            .map(|i| {
                let l = format!("{pre}encoder.layer.{i}.");
                let b = |s: &str| one(format!("{l}{s}"));
                let alt = |old: &str, new: &str| vec![format!("{l}{old}"), format!("{l}{new}")];
                let mut qkv_w = Vec::with_capacity(3 * d * d);
                let mut qkv_b = Vec::with_capacity(3 * d);
                for (old, new) in [("query", "q_proj"), ("key", "k_proj"), ("value", "v_proj")] {
                    qkv_w.extend(r.get(
                        &alt(
                            &format!("attention.attention.{old}.weight"),
                            &format!("attention.{new}.weight"),
                        ),
                        &[d, d],
                    )?);
                    qkv_b.extend(r.get(
                        &alt(
                            &format!("attention.attention.{old}.bias"),
                            &format!("attention.{new}.bias"),
                        ),
                        &[d],
                    )?);
                }
                let attn = Attn {
                    qkv_w,
                    qkv_b,
                    proj_w: r.get(
                        &alt("attention.output.dense.weight", "attention.o_proj.weight"),
                        &[d, d],
                    )?,
                    proj_b: r.get(
                        &alt("attention.output.dense.bias", "attention.o_proj.bias"),
                        &[d],
                    )?,
                };
                block_weights(
                    r,
                    &b,
                    c,
                    attn,
                    ["layer_scale1.lambda1", "layer_scale2.lambda1"],
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            config: c.clone(),
            cls: r.get(&k("embeddings.cls_token"), &[1, 1, d])?,
            pos: r.get(&k("embeddings.position_embeddings"), &[1, 1 + g * g, d])?,
            patch_w: r.get(
                &k("embeddings.patch_embeddings.projection.weight"),
                &[d, 3, p, p],
            )?,
            patch_b: r.get(&k("embeddings.patch_embeddings.projection.bias"), &[d])?,
            blocks,
            norm_w: r.get(&k("layernorm.weight"), &[d])?,
            norm_b: r.get(&k("layernorm.bias"), &[d])?,
        })
    }

    /// The tensors in `layout`'s names and shapes (f32), e.g. to write stand-in weights.
    pub fn to_tensors(&self, layout: Layout) -> BTreeMap<String, (Vec<usize>, Vec<f32>)> {
        let c = &self.config;
        let (d, h, p, g) = (c.dim, c.mlp_hidden, c.patch, c.pos_grid);
        let mut t = BTreeMap::new();
        let mut put = |k: String, shape: Vec<usize>, v: &[f32]| {
            t.insert(k, (shape, v.to_vec()));
        };
        match layout {
            Layout::Original => {
                put("pretrained.cls_token".into(), vec![1, 1, d], &self.cls);
                put("pretrained.mask_token".into(), vec![1, d], &vec![0.0; d]);
                put(
                    "pretrained.pos_embed".into(),
                    vec![1, 1 + g * g, d],
                    &self.pos,
                );
                put(
                    "pretrained.patch_embed.proj.weight".into(),
                    vec![d, 3, p, p],
                    &self.patch_w,
                );
                put(
                    "pretrained.patch_embed.proj.bias".into(),
                    vec![d],
                    &self.patch_b,
                );
                for (i, b) in self.blocks.iter().enumerate() {
                    let n = |s: &str| format!("pretrained.blocks.{i}.{s}");
                    put(n("norm1.weight"), vec![d], &b.norm1_w);
                    put(n("norm1.bias"), vec![d], &b.norm1_b);
                    put(n("attn.qkv.weight"), vec![3 * d, d], &b.qkv_w);
                    put(n("attn.qkv.bias"), vec![3 * d], &b.qkv_b);
                    put(n("attn.proj.weight"), vec![d, d], &b.proj_w);
                    put(n("attn.proj.bias"), vec![d], &b.proj_b);
                    put(n("ls1.gamma"), vec![d], &b.ls1);
                    put(n("norm2.weight"), vec![d], &b.norm2_w);
                    put(n("norm2.bias"), vec![d], &b.norm2_b);
                    put(n("mlp.fc1.weight"), vec![h, d], &b.fc1_w);
                    put(n("mlp.fc1.bias"), vec![h], &b.fc1_b);
                    put(n("mlp.fc2.weight"), vec![d, h], &b.fc2_w);
                    put(n("mlp.fc2.bias"), vec![d], &b.fc2_b);
                    put(n("ls2.gamma"), vec![d], &b.ls2);
                }
                put("pretrained.norm.weight".into(), vec![d], &self.norm_w);
                put("pretrained.norm.bias".into(), vec![d], &self.norm_b);
            }
            Layout::HfBackbone | Layout::HfBare => {
                let pre = if layout == Layout::HfBackbone {
                    "backbone."
                } else {
                    ""
                };
                put(
                    format!("{pre}embeddings.cls_token"),
                    vec![1, 1, d],
                    &self.cls,
                );
                put(
                    format!("{pre}embeddings.mask_token"),
                    vec![1, d],
                    &vec![0.0; d],
                );
                put(
                    format!("{pre}embeddings.position_embeddings"),
                    vec![1, 1 + g * g, d],
                    &self.pos,
                );
                put(
                    format!("{pre}embeddings.patch_embeddings.projection.weight"),
                    vec![d, 3, p, p],
                    &self.patch_w,
                );
                put(
                    format!("{pre}embeddings.patch_embeddings.projection.bias"),
                    vec![d],
                    &self.patch_b,
                );
                for (i, b) in self.blocks.iter().enumerate() {
                    let n = |s: &str| format!("{pre}encoder.layer.{i}.{s}");
                    put(n("norm1.weight"), vec![d], &b.norm1_w);
                    put(n("norm1.bias"), vec![d], &b.norm1_b);
                    for (j, q) in ["query", "key", "value"].iter().enumerate() {
                        put(
                            n(&format!("attention.attention.{q}.weight")),
                            vec![d, d],
                            &b.qkv_w[j * d * d..(j + 1) * d * d],
                        );
                        put(
                            n(&format!("attention.attention.{q}.bias")),
                            vec![d],
                            &b.qkv_b[j * d..(j + 1) * d],
                        );
                    }
                    put(n("attention.output.dense.weight"), vec![d, d], &b.proj_w);
                    put(n("attention.output.dense.bias"), vec![d], &b.proj_b);
                    put(n("layer_scale1.lambda1"), vec![d], &b.ls1);
                    put(n("norm2.weight"), vec![d], &b.norm2_w);
                    put(n("norm2.bias"), vec![d], &b.norm2_b);
                    put(n("mlp.fc1.weight"), vec![h, d], &b.fc1_w);
                    put(n("mlp.fc1.bias"), vec![h], &b.fc1_b);
                    put(n("mlp.fc2.weight"), vec![d, h], &b.fc2_w);
                    put(n("mlp.fc2.bias"), vec![d], &b.fc2_b);
                    put(n("layer_scale2.lambda1"), vec![d], &b.ls2);
                }
                put(format!("{pre}layernorm.weight"), vec![d], &self.norm_w);
                put(format!("{pre}layernorm.bias"), vec![d], &self.norm_b);
            }
        }
        t
    }

    /// Serialises to safetensors bytes in `layout`, with tensors stored as `dtype`
    /// (`F32`, `F16` or `BF16`).
    pub fn to_safetensors(&self, layout: Layout, dtype: Dtype) -> Result<Vec<u8>> {
        let tensors = self.to_tensors(layout);
        let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(tensors.len());
        for (k, (shape, v)) in tensors {
            let bytes: Vec<u8> = match dtype {
                Dtype::F32 => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                Dtype::F16 => v
                    .iter()
                    .flat_map(|x| half::f16::from_f32(*x).to_le_bytes())
                    .collect(),
                Dtype::BF16 => v
                    .iter()
                    .flat_map(|x| half::bf16::from_f32(*x).to_le_bytes())
                    .collect(),
                other => {
                    return Err(Error::TensorDtype {
                        name: k,
                        dtype: format!("{other:?}"),
                    });
                }
            };
            bufs.push((k, shape, bytes));
        }
        let views: Vec<(String, TensorView<'_>)> = bufs
            .iter()
            .map(|(k, s, b)| {
                TensorView::new(dtype, s.clone(), b)
                    .map(|v| (k.clone(), v))
                    .map_err(|e| Error::Weights {
                        what: k.clone(),
                        reason: e.to_string(),
                    })
            })
            .collect::<Result<_>>()?;
        safetensors::tensor::serialize(views, None).map_err(|e| Error::Weights {
            what: "serialize".into(),
            reason: e.to_string(),
        })
    }

    /// Seeded random weights in the real shapes, for machines without the checkpoint: weights
    /// ~ N(0, 0.02²)-like (uniform with that std), norms 1, biases small, LayerScale 0.1 so the
    /// patch signal survives 12 residual blocks, position embeddings ~ N(0, 0.02²). Everything
    /// built on them is a stand-in and must be labelled so.
    pub fn standin(config: &EncoderConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let c = config;
        let (d, h, p, g) = (c.dim, c.mlp_hidden, c.patch, c.pos_grid);
        let mut s = seed ^ 0x7469_6E79_6E61_7600;
        let mut rnd = |n: usize, std: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
                    let mut z = s;
                    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                    z ^= z >> 31;
                    let u = (z >> 40) as f32 / (1u64 << 24) as f32; // [0, 1)
                    (u * 2.0 - 1.0) * std * 3f32.sqrt()
                })
                .collect()
        };
        let ones = |n: usize| vec![1.0f32; n];
        let fan = |fan_in: usize| (1.0 / fan_in as f32).sqrt();
        let blocks = (0..c.depth)
            .map(|_| BlockWeights {
                norm1_w: ones(d),
                norm1_b: vec![0.0; d],
                qkv_w: rnd(3 * d * d, fan(d)),
                qkv_b: rnd(3 * d, 0.02),
                proj_w: rnd(d * d, fan(d)),
                proj_b: rnd(d, 0.02),
                ls1: vec![0.1; d],
                norm2_w: ones(d),
                norm2_b: vec![0.0; d],
                fc1_w: rnd(h * d, fan(d)),
                fc1_b: rnd(h, 0.02),
                fc2_w: rnd(d * h, fan(h)),
                fc2_b: rnd(d, 0.02),
                ls2: vec![0.1; d],
            })
            .collect();
        Ok(Self {
            config: c.clone(),
            cls: rnd(d, 0.02),
            pos: rnd((1 + g * g) * d, 0.02),
            patch_w: rnd(d * 3 * p * p, fan(3 * p * p)),
            patch_b: rnd(d, 0.02),
            blocks,
            norm_w: ones(d),
            norm_b: vec![0.0; d],
        })
    }
}
