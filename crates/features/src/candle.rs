//! Pure-Rust EfficientNet-Lite0 on `candle` (CPU), for machines without the ONNX Runtime library.
//!
//! The network is rebuilt from the safetensors file that `tools/convert_efficientnet_lite0.py` writes
//! beside the ONNX model: batch norm is already folded into every convolution, and the file's metadata
//! describes the block list, so nothing about the architecture is hard-coded here beyond the layer kinds
//! (stem, inverted-residual blocks, head, classifier) and TF "SAME" padding.
//!
//! Activations are kept channels-last (`[H, W, C]` per image). Pointwise convolutions, and the stem
//! over image patches, are then plain matrix products and go through candle's GEMM. Depthwise
//! convolutions do not: candle runs a grouped convolution one group at a time, which is far slower
//! than the rest of the network together, so they have a dedicated kernel here.

use std::collections::HashMap;
use std::fs;
use std::ops::Range;
use std::path::Path;

use candle_core::{
    CpuStorage, CustomOp1, DType, Device, InplaceOp1, InplaceOp2, Layout, Shape, Tensor,
};
use image::RgbImage;
use serde::Deserialize;
use sha2::{Digest, Sha256};

use super::manifest::ManifestError;
use super::{
    normalise_batch, Embedding, FeatureBackend, FeatureError, ModelManifest, MANIFEST_FILE,
};

/// The converter documents the stem as a stride-2 convolution; the block strides come from the metadata.
const STEM_STRIDE: usize = 2;

/// Largest number of threads a depthwise layer is split over.
const MAX_DEPTHWISE_THREADS: usize = 8;

/// Below this many multiply-adds a depthwise layer runs on the calling thread: starting threads costs
/// tens of microseconds, more than the late, small layers take.
const PARALLEL_DEPTHWISE_MIN_WORK: usize = 1 << 20;

/// Channels the depthwise kernel accumulates together. Sixteen accumulators fill two AVX or four SSE
/// registers, so they stay in registers across all the taps of a pixel.
const LANES: usize = 16;

fn runtime<E: std::fmt::Display>(context: &str) -> impl FnOnce(E) -> FeatureError + '_ {
    move |e| FeatureError::Runtime(format!("{context}: {e}"))
}

/// One inverted-residual block as the converter describes it in the safetensors metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
struct BlockSpec {
    expand: usize,
    kernel: usize,
    stride: usize,
    #[serde(rename = "in")]
    input: usize,
    out: usize,
    skip: bool,
}

/// TF "SAME" padding along one axis: `(before, after, output size)`. The odd pixel goes after, which is
/// where TensorFlow puts it and so where the ported weights expect it.
fn same_padding(size: usize, kernel: usize, stride: usize) -> (usize, usize, usize) {
    let out = size.div_ceil(stride);
    let total = ((out - 1) * stride + kernel).saturating_sub(size);
    (total / 2, total - total / 2, out)
}

#[inline]
fn relu6(v: f32) -> f32 {
    v.clamp(0.0, 6.0)
}

/// A square-kernel convolution with TF "SAME" padding over an `h × w` image.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    h: usize,
    w: usize,
    kernel: usize,
    stride: usize,
    pad_top: usize,
    pad_left: usize,
    out_h: usize,
    out_w: usize,
}

impl Geometry {
    fn new(h: usize, w: usize, kernel: usize, stride: usize) -> Self {
        let (pad_top, _, out_h) = same_padding(h, kernel, stride);
        let (pad_left, _, out_w) = same_padding(w, kernel, stride);
        Self {
            h,
            w,
            kernel,
            stride,
            pad_top,
            pad_left,
            out_h,
            out_w,
        }
    }

    /// For output index `o` along an axis of `size` pixels padded by `pad`: the input index of kernel
    /// tap 0 (negative inside the padding) and the taps that fall inside the image. Skipping the
    /// others is what zero padding means.
    #[inline]
    fn taps(&self, o: usize, pad: usize, size: usize) -> (isize, Range<usize>) {
        let first = (o * self.stride) as isize - pad as isize;
        let lo = (-first).clamp(0, self.kernel as isize) as usize;
        let hi = (size as isize - first).clamp(lo as isize, self.kernel as isize) as usize;
        (first, lo..hi)
    }

    #[inline]
    fn rows(&self, oy: usize) -> (isize, Range<usize>) {
        self.taps(oy, self.pad_top, self.h)
    }

    #[inline]
    fn cols(&self, ox: usize) -> (isize, Range<usize>) {
        self.taps(ox, self.pad_left, self.w)
    }
}

fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("expected f32 storage");
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("expected a contiguous tensor"),
    }
}

fn contiguous_f32_mut<'a>(
    storage: &'a mut CpuStorage,
    layout: &Layout,
) -> candle_core::Result<&'a mut [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("expected f32 storage");
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&mut data[start..end]),
        None => candle_core::bail!("expected a contiguous tensor"),
    }
}

/// Adds a per-channel bias to a channels-last tensor in place, optionally followed by ReLU6.
struct BiasAct<'a> {
    bias: &'a [f32],
    relu6: bool,
}

impl InplaceOp1 for BiasAct<'_> {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> candle_core::Result<()> {
        let data = contiguous_f32_mut(storage, layout)?;
        if self.bias.is_empty() || data.len() % self.bias.len() != 0 {
            candle_core::bail!(
                "bias of {} does not fit {} values",
                self.bias.len(),
                data.len()
            );
        }
        for px in data.chunks_exact_mut(self.bias.len()) {
            if self.relu6 {
                px.iter_mut()
                    .zip(self.bias)
                    .for_each(|(v, b)| *v = relu6(*v + b));
            } else {
                px.iter_mut().zip(self.bias).for_each(|(v, b)| *v += b);
            }
        }
        Ok(())
    }
}

/// Adds a per-channel bias and the block input (the residual) to a channels-last tensor in place.
struct BiasResidual<'a> {
    bias: &'a [f32],
}

impl InplaceOp2 for BiasResidual<'_> {
    fn name(&self) -> &'static str {
        "bias-residual"
    }

    fn cpu_fwd(
        &self,
        dst: &mut CpuStorage,
        dst_layout: &Layout,
        src: &CpuStorage,
        src_layout: &Layout,
    ) -> candle_core::Result<()> {
        let data = contiguous_f32_mut(dst, dst_layout)?;
        let residual = contiguous_f32(src, src_layout)?;
        let c = self.bias.len();
        if c == 0 || data.len() % c != 0 || residual.len() != data.len() {
            candle_core::bail!("residual or bias does not fit the block output");
        }
        for (px, res) in data.chunks_exact_mut(c).zip(residual.chunks_exact(c)) {
            px.iter_mut()
                .zip(res)
                .zip(self.bias)
                .for_each(|((v, r), b)| *v += b + r);
        }
        Ok(())
    }
}

/// A 1×1 convolution on a channels-last image is the matrix product `[H·W, C] × [C, O]`.
struct Pointwise {
    /// `[C, O]`.
    weight: Tensor,
    bias: Vec<f32>,
}

impl Pointwise {
    /// `x` is `[H, W, C]`; with `residual`, the block input is added and no activation follows.
    fn forward(
        &self,
        x: &Tensor,
        relu6: bool,
        residual: Option<&Tensor>,
    ) -> candle_core::Result<Tensor> {
        let (h, w, c) = x.dims3()?;
        let y = x.reshape((h * w, c))?.matmul(&self.weight)?;
        match residual {
            Some(r) => y.inplace_op2(r, &BiasResidual { bias: &self.bias })?,
            None => y.inplace_op1(&BiasAct {
                bias: &self.bias,
                relu6,
            })?,
        }
        y.reshape((h, w, self.bias.len()))
    }
}

/// Depthwise convolution with bias and ReLU6 over a contiguous channels-last `[H, W, C]` tensor.
///
/// Channels-last is what makes this fast: every tap of a pixel multiplies a contiguous run of channels
/// by a contiguous run of weights, so the inner loop is a plain vector multiply-add however small the
/// image gets, and the padding only decides which taps run.
struct Depthwise {
    /// `[k·k, C]`, tap-major.
    weight: Vec<f32>,
    bias: Vec<f32>,
    kernel: usize,
    stride: usize,
    threads: usize,
}

#[inline(always)]
fn multiply_add<const FUSED: bool>(a: f32, b: f32, acc: f32) -> f32 {
    if FUSED {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

/// Output rows `rows` of a depthwise layer into `out` (exactly those rows). `FUSED` uses fused
/// multiply-add, which is only fast where the caller is compiled for FMA.
#[inline(always)]
fn depthwise_rows_impl<const FUSED: bool>(
    input: &[f32],
    weight: &[f32],
    bias: &[f32],
    g: &Geometry,
    rows: Range<usize>,
    out: &mut [f32],
) {
    let c = bias.len();
    let blocked = c - c % LANES;
    for (oy, out_row) in rows.zip(out.chunks_exact_mut(g.out_w * c)) {
        let (y0, ys) = g.rows(oy);
        for (ox, px) in out_row.chunks_exact_mut(c).enumerate() {
            let (x0, xs) = g.cols(ox);
            for cb in (0..blocked).step_by(LANES) {
                let mut acc: [f32; LANES] = bias[cb..cb + LANES].try_into().expect("LANES long");
                for ky in ys.clone() {
                    let iy = (y0 + ky as isize) as usize;
                    for kx in xs.clone() {
                        let ix = (x0 + kx as isize) as usize;
                        let src = &input[(iy * g.w + ix) * c + cb..][..LANES];
                        let tap = &weight[(ky * g.kernel + kx) * c + cb..][..LANES];
                        for j in 0..LANES {
                            acc[j] = multiply_add::<FUSED>(tap[j], src[j], acc[j]);
                        }
                    }
                }
                for (o, a) in px[cb..cb + LANES].iter_mut().zip(acc) {
                    *o = relu6(a);
                }
            }
            for ch in blocked..c {
                let mut acc = bias[ch];
                for ky in ys.clone() {
                    let iy = (y0 + ky as isize) as usize;
                    for kx in xs.clone() {
                        let ix = (x0 + kx as isize) as usize;
                        acc = multiply_add::<FUSED>(
                            weight[(ky * g.kernel + kx) * c + ch],
                            input[(iy * g.w + ix) * c + ch],
                            acc,
                        );
                    }
                }
                px[ch] = relu6(acc);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn depthwise_rows_avx2(
    input: &[f32],
    weight: &[f32],
    bias: &[f32],
    g: &Geometry,
    rows: Range<usize>,
    out: &mut [f32],
) {
    depthwise_rows_impl::<true>(input, weight, bias, g, rows, out);
}

fn depthwise_rows(
    input: &[f32],
    weight: &[f32],
    bias: &[f32],
    g: &Geometry,
    rows: Range<usize>,
    out: &mut [f32],
) {
    // The default x86-64 target only promises SSE2; where the CPU has AVX2 and FMA, a copy compiled for
    // them runs the inner loop twice as wide.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has just been checked for the features the function is compiled with.
        unsafe { depthwise_rows_avx2(input, weight, bias, g, rows, out) };
        return;
    }
    depthwise_rows_impl::<false>(input, weight, bias, g, rows, out);
}

impl CustomOp1 for Depthwise {
    fn name(&self) -> &'static str {
        "depthwise-conv-relu6"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let input = contiguous_f32(storage, layout)?;
        let (h, w, c) = layout.shape().dims3()?;
        if c != self.bias.len() || self.weight.len() != self.kernel * self.kernel * c {
            candle_core::bail!(
                "depthwise layer has {} channels, input has {c}",
                self.bias.len()
            );
        }
        let g = Geometry::new(h, w, self.kernel, self.stride);
        let row_len = g.out_w * c;
        let mut out = vec![0f32; g.out_h * row_len];
        let work = out.len() * self.kernel * self.kernel;
        let threads = if work >= PARALLEL_DEPTHWISE_MIN_WORK {
            self.threads.min(g.out_h).max(1)
        } else {
            1
        };
        if threads == 1 {
            depthwise_rows(input, &self.weight, &self.bias, &g, 0..g.out_h, &mut out);
        } else {
            let per = g.out_h.div_ceil(threads);
            let (weight, bias, g) = (&self.weight, &self.bias, &g);
            std::thread::scope(|scope| {
                let mut chunks = out.chunks_mut(per * row_len).enumerate();
                let first = chunks.next();
                for (i, chunk) in chunks {
                    let rows = i * per..(i * per + per).min(g.out_h);
                    scope.spawn(move || depthwise_rows(input, weight, bias, g, rows, chunk));
                }
                // The calling thread takes a share instead of idling until the others finish.
                if let Some((_, chunk)) = first {
                    depthwise_rows(input, weight, bias, g, 0..per.min(g.out_h), chunk);
                }
            });
        }
        Ok((CpuStorage::F32(out), Shape::from((g.out_h, g.out_w, c))))
    }
}

struct Block {
    expand: Option<Pointwise>,
    depthwise: Depthwise,
    project: Pointwise,
    skip: bool,
}

impl Block {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let hidden = match &self.expand {
            Some(expand) => expand.forward(x, true, None)?,
            None => x.clone(),
        };
        let hidden = hidden.apply_op1_no_bwd(&self.depthwise)?;
        self.project.forward(&hidden, false, self.skip.then_some(x))
    }
}

/// EfficientNet-Lite0 implemented on candle's CPU backend. Activations are kept channels-last
/// (`[H, W, C]` per image) from the stem on.
pub struct CandleBackend {
    manifest: ModelManifest,
    device: Device,
    /// `[3·k·k, 32]`: the stem as a matrix product over image patches.
    stem_weight: Tensor,
    stem_bias: Vec<f32>,
    stem_kernel: usize,
    blocks: Vec<Block>,
    head: Pointwise,
    /// `[feature_dim, num_classes]`.
    classifier_weight: Tensor,
    classifier_bias: Vec<f32>,
}

/// The metadata the converter writes; anything this backend cannot run is refused at load time instead
/// of producing different vectors.
fn read_architecture(bytes: &[u8], path: &Path) -> Result<Vec<BlockSpec>, FeatureError> {
    let bad = |message: String| FeatureError::Runtime(format!("{}: {message}", path.display()));
    let header_len = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
        .ok_or_else(|| bad("too short for a safetensors file".to_owned()))?;
    let header = usize::try_from(header_len)
        .ok()
        .and_then(|n| bytes.get(8..8usize.checked_add(n)?))
        .ok_or_else(|| bad(format!("header length {header_len} exceeds the file")))?;
    let header: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| bad(format!("unreadable header: {e}")))?;
    let meta = |key: &str| -> Result<&str, FeatureError> {
        header["__metadata__"][key]
            .as_str()
            .ok_or_else(|| bad(format!("metadata has no `{key}`")))
    };
    for (key, wanted) in [("padding", "tf_same"), ("activation", "relu6")] {
        let value = meta(key)?;
        if value != wanted {
            return Err(bad(format!(
                "{key} `{value}` is not supported (only `{wanted}`)"
            )));
        }
    }
    let blocks: Vec<BlockSpec> = serde_json::from_str(meta("architecture")?)
        .map_err(|e| bad(format!("unreadable architecture: {e}")))?;
    if blocks.is_empty() {
        return Err(bad("architecture lists no blocks".to_owned()));
    }
    for (i, b) in blocks.iter().enumerate() {
        if b.expand == 0 || b.kernel == 0 || b.stride == 0 || b.input == 0 || b.out == 0 {
            return Err(bad(format!("block {i} has a zero setting: {b:?}")));
        }
        if b.skip && (b.stride != 1 || b.input != b.out) {
            return Err(bad(format!("block {i} skips across a shape change: {b:?}")));
        }
        if i > 0 && blocks[i - 1].out != b.input {
            return Err(bad(format!(
                "block {i} takes {} channels, block {} gives {}",
                b.input,
                i - 1,
                blocks[i - 1].out
            )));
        }
    }
    Ok(blocks)
}

struct Weights {
    tensors: HashMap<String, Tensor>,
    path: std::path::PathBuf,
}

impl Weights {
    fn take(&mut self, name: &str, shape: &[usize]) -> Result<Tensor, FeatureError> {
        let t = self.tensors.remove(name).ok_or_else(|| {
            FeatureError::Runtime(format!("{} has no tensor `{name}`", self.path.display()))
        })?;
        if t.dims() != shape || t.dtype() != DType::F32 {
            return Err(FeatureError::Runtime(format!(
                "{}: `{name}` is {:?} {:?}, expected F32 {shape:?}",
                self.path.display(),
                t.dtype(),
                t.dims()
            )));
        }
        Ok(t)
    }

    fn take_vec(&mut self, name: &str, len: usize) -> Result<Vec<f32>, FeatureError> {
        self.take(name, &[len])?
            .to_vec1()
            .map_err(runtime("cannot read weights"))
    }

    fn pointwise(
        &mut self,
        prefix: &str,
        out: usize,
        input: usize,
    ) -> Result<Pointwise, FeatureError> {
        let weight = self
            .take(&format!("{prefix}.weight"), &[out, input, 1, 1])?
            .reshape((out, input))
            .and_then(|t| t.t()?.contiguous())
            .map_err(runtime("cannot transpose weights"))?;
        let bias = self.take_vec(&format!("{prefix}.bias"), out)?;
        Ok(Pointwise { weight, bias })
    }
}

impl CandleBackend {
    /// Loads the safetensors weights described by `manifest` from `model_dir`, checking their digest.
    pub fn load(manifest: ModelManifest, model_dir: &Path) -> Result<Self, FeatureError> {
        let manifest_error = |source: ManifestError| FeatureError::Manifest {
            path: model_dir.join(MANIFEST_FILE),
            source,
        };
        manifest.validate().map_err(manifest_error)?;
        // Without a digest the weights could differ from the ONNX model the id names, and vectors from
        // the two backends would be mixed under one id.
        let expected = manifest.safetensors_sha256.clone().ok_or_else(|| {
            manifest_error(ManifestError::Invalid {
                field: "safetensors_sha256",
                reason: "missing; the candle backend needs it to trust the weights".to_owned(),
            })
        })?;
        let path = manifest.safetensors_path(model_dir);
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(FeatureError::ModelMissing { path })
            }
            Err(e) => return Err(FeatureError::io(&path, &e)),
        };
        // Hashing the bytes that are parsed, rather than the file before reading it, leaves no window
        // for the file to change in between.
        let actual: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        if !actual.eq_ignore_ascii_case(&expected) {
            return Err(FeatureError::Corrupt {
                path,
                expected,
                actual,
            });
        }
        let specs = read_architecture(&bytes, &path)?;
        let device = Device::Cpu;
        let tensors = candle_core::safetensors::load_buffer(&bytes, &device)
            .map_err(|e| FeatureError::Runtime(format!("cannot read {}: {e}", path.display())))?;
        drop(bytes);
        let mut weights = Weights { tensors, path };

        let stem_channels = specs[0].input;
        let stem = weights
            .tensors
            .get("stem.weight")
            .map(|t| t.dims().to_vec())
            .unwrap_or_default();
        let stem_kernel = match stem[..] {
            [_, 3, k, k2] if k == k2 && k > 0 => k,
            _ => {
                return Err(FeatureError::Runtime(format!(
                    "{}: `stem.weight` is {stem:?}, expected [{stem_channels}, 3, k, k]",
                    weights.path.display()
                )))
            }
        };
        let stem_weight = weights
            .take("stem.weight", &[stem_channels, 3, stem_kernel, stem_kernel])?
            .reshape((stem_channels, 3 * stem_kernel * stem_kernel))
            .and_then(|t| t.t()?.contiguous())
            .map_err(runtime("cannot transpose weights"))?;
        let stem_bias = weights.take_vec("stem.bias", stem_channels)?;

        let threads = std::thread::available_parallelism()
            .map_or(1, usize::from)
            .min(MAX_DEPTHWISE_THREADS);
        let mut blocks = Vec::with_capacity(specs.len());
        for (i, spec) in specs.iter().enumerate() {
            let hidden = spec.input * spec.expand;
            let expand = if spec.expand == 1 {
                None
            } else {
                Some(weights.pointwise(&format!("blocks.{i}.expand"), hidden, spec.input)?)
            };
            let k = spec.kernel;
            let weight = weights
                .take(&format!("blocks.{i}.depthwise.weight"), &[hidden, 1, k, k])?
                .reshape((hidden, k * k))
                .and_then(|t| t.t()?.flatten_all()?.to_vec1())
                .map_err(runtime("cannot read weights"))?;
            let bias = weights.take_vec(&format!("blocks.{i}.depthwise.bias"), hidden)?;
            let project = weights.pointwise(&format!("blocks.{i}.project"), spec.out, hidden)?;
            blocks.push(Block {
                expand,
                depthwise: Depthwise {
                    weight,
                    bias,
                    kernel: k,
                    stride: spec.stride,
                    threads,
                },
                project,
                skip: spec.skip,
            });
        }
        let last = specs.last().map_or(stem_channels, |b| b.out);
        let head = weights.pointwise("head", manifest.feature_dim, last)?;
        let classes = weights
            .tensors
            .get("classifier.bias")
            .map_or(0, |t| t.elem_count());
        if let Some(n) = manifest.num_classes {
            if n != classes {
                return Err(FeatureError::Runtime(format!(
                    "{} has {classes} classes, the manifest says {n}",
                    weights.path.display()
                )));
            }
        }
        let classifier_weight = weights
            .take("classifier.weight", &[classes, manifest.feature_dim])?
            .t()
            .and_then(|t| t.contiguous())
            .map_err(runtime("cannot transpose weights"))?;
        let classifier_bias = weights.take_vec("classifier.bias", classes)?;
        // A tensor nothing asked for means the file describes a different network than the metadata,
        // for instance an expansion layer in a block that is said to have none.
        if !weights.tensors.is_empty() {
            let mut extra: Vec<&str> = weights.tensors.keys().map(String::as_str).collect();
            extra.sort_unstable();
            return Err(FeatureError::Runtime(format!(
                "{} has tensors the architecture does not use: {}",
                weights.path.display(),
                extra.join(", ")
            )));
        }

        Ok(Self {
            manifest,
            device,
            stem_weight,
            stem_bias,
            stem_kernel,
            blocks,
            head,
            classifier_weight,
            classifier_bias,
        })
    }

    /// Reads the manifest from `model_dir` and loads the model.
    pub fn open(model_dir: &Path) -> Result<Self, FeatureError> {
        let manifest = ModelManifest::load(model_dir)?;
        Self::load(manifest, model_dir)
    }

    /// The stem convolution as a matrix product: one row of `3·k·k` pixels per output pixel, in the
    /// weights' (channel, row, column) order, with zeros for the padding.
    fn stem_patches(&self, chw: &[f32], size: usize) -> (Geometry, Vec<f32>) {
        let k = self.stem_kernel;
        let g = Geometry::new(size, size, k, STEM_STRIDE);
        let width = 3 * k * k;
        let mut patches = vec![0f32; g.out_h * g.out_w * width];
        for (oy, rows) in patches.chunks_exact_mut(g.out_w * width).enumerate() {
            let (y0, ys) = g.rows(oy);
            for (ox, patch) in rows.chunks_exact_mut(width).enumerate() {
                let (x0, xs) = g.cols(ox);
                for (plane, taps) in chw
                    .chunks_exact(size * size)
                    .zip(patch.chunks_exact_mut(k * k))
                {
                    for ky in ys.clone() {
                        let row = &plane[(y0 + ky as isize) as usize * size..][..size];
                        for kx in xs.clone() {
                            taps[ky * k + kx] = row[(x0 + kx as isize) as usize];
                        }
                    }
                }
            }
        }
        (g, patches)
    }

    /// Pooled features of one normalised `[3, H, W]` image.
    fn features(&self, chw: &[f32], size: usize) -> candle_core::Result<Tensor> {
        let (g, patches) = self.stem_patches(chw, size);
        let x = Tensor::from_vec(patches, (g.out_h * g.out_w, ()), &self.device)?
            .matmul(&self.stem_weight)?;
        x.inplace_op1(&BiasAct {
            bias: &self.stem_bias,
            relu6: true,
        })?;
        let mut x = x.reshape((g.out_h, g.out_w, self.stem_bias.len()))?;
        for block in &self.blocks {
            x = block.forward(&x)?;
        }
        let x = self.head.forward(&x, true, None)?;
        x.flatten_to(1)?.mean(0)
    }

    /// Features and logits of a normalised NCHW batch.
    fn forward(&self, data: &[f32]) -> candle_core::Result<Vec<Embedding>> {
        let size = self.manifest.input_size as usize;
        let per_image = 3 * size * size;
        let pooled = data
            .chunks_exact(per_image)
            .map(|chw| self.features(chw, size))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let features = Tensor::stack(&pooled, 0)?;
        let logits = features.matmul(&self.classifier_weight)?;
        let features = features.to_vec2::<f32>()?;
        let logits = logits.to_vec2::<f32>()?;
        Ok(features
            .into_iter()
            .zip(logits)
            .map(|(features, mut logits)| {
                logits
                    .iter_mut()
                    .zip(&self.classifier_bias)
                    .for_each(|(l, b)| *l += b);
                Embedding { features, logits }
            })
            .collect())
    }
}

impl FeatureBackend for CandleBackend {
    fn embed(&mut self, batch: &[RgbImage]) -> Result<Vec<Embedding>, FeatureError> {
        if batch.is_empty() {
            return Ok(Vec::new());
        }
        let data = normalise_batch(batch, &self.manifest)?;
        self.forward(&data).map_err(runtime("inference failed"))
    }

    fn manifest(&self) -> &ModelManifest {
        &self.manifest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values in [-1, 1) so failures reproduce.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 23) as f32) - 1.0
            })
            .collect()
    }

    /// Direct transcription of TF "SAME" depthwise convolution on `[H, W, C]` with `[k, k, C]`
    /// weights: zero outside the image, the odd pad pixel after.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        input: &[f32],
        h: usize,
        w: usize,
        c: usize,
        weight: &[f32],
        bias: &[f32],
        k: usize,
        s: usize,
    ) -> Vec<f32> {
        let (pt, _, oh) = same_padding(h, k, s);
        let (pl, _, ow) = same_padding(w, k, s);
        let mut out = Vec::with_capacity(oh * ow * c);
        for oy in 0..oh {
            for ox in 0..ow {
                for ch in 0..c {
                    let mut acc = bias[ch];
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (oy * s + ky) as isize - pt as isize;
                            let ix = (ox * s + kx) as isize - pl as isize;
                            if (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix) {
                                acc += weight[(ky * k + kx) * c + ch]
                                    * input[(iy as usize * w + ix as usize) * c + ch];
                            }
                        }
                    }
                    out.push(relu6(acc));
                }
            }
        }
        out
    }

    #[test]
    fn same_padding_puts_the_odd_pixel_after() {
        assert_eq!(same_padding(224, 3, 2), (0, 1, 112));
        assert_eq!(same_padding(112, 3, 1), (1, 1, 112));
        assert_eq!(same_padding(112, 5, 2), (1, 2, 56));
        assert_eq!(same_padding(7, 5, 1), (2, 2, 7));
        assert_eq!(same_padding(1, 5, 2), (2, 2, 1));
    }

    #[test]
    fn depthwise_kernel_matches_the_definition() {
        let mut seed = 1;
        // Channel counts below, at and beyond the register block, images smaller than the kernel, and
        // one layer large enough to be split over threads.
        for (h, w, c) in [
            (7, 7, 3),
            (8, 8, 16),
            (9, 5, 37),
            (1, 1, 16),
            (2, 3, 2),
            (64, 64, 64),
        ] {
            for k in [3, 5] {
                for s in [1, 2] {
                    for threads in [1, 3] {
                        seed += 1;
                        // Scaled up so that ReLU6 clips at both ends.
                        let input: Vec<f32> =
                            values(h * w * c, seed).iter().map(|v| 4.0 * v).collect();
                        let weight = values(k * k * c, seed + 100);
                        let bias = values(c, seed + 200);
                        let op = Depthwise {
                            weight: weight.clone(),
                            bias: bias.clone(),
                            kernel: k,
                            stride: s,
                            threads,
                        };
                        let x = Tensor::from_vec(input.clone(), (h, w, c), &Device::Cpu).unwrap();
                        let got = x.apply_op1_no_bwd(&op).unwrap();
                        let want = reference(&input, h, w, c, &weight, &bias, k, s);
                        let (_, _, oh) = same_padding(h, k, s);
                        let (_, _, ow) = same_padding(w, k, s);
                        assert_eq!(got.dims(), &[oh, ow, c]);
                        let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                        // The portable path too, which the dispatch skips on CPUs with AVX2.
                        let g = Geometry::new(h, w, k, s);
                        let mut portable = vec![0f32; want.len()];
                        depthwise_rows_impl::<false>(
                            &input,
                            &weight,
                            &bias,
                            &g,
                            0..g.out_h,
                            &mut portable,
                        );
                        for (path, got) in [("dispatched", &got), ("portable", &portable)] {
                            let worst = got
                                .iter()
                                .zip(&want)
                                .map(|(a, b)| (a - b).abs())
                                .fold(0.0f32, f32::max);
                            assert!(
                                worst < 1e-5,
                                "{path} {h}x{w}x{c} k{k} s{s} t{threads}: off by {worst}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn pointwise_adds_bias_activation_and_residual() {
        // One row of two pixels with two channels each.
        let x = Tensor::from_vec(vec![1f32, -2.0, 3.0, 10.0], (1, 2, 2), &Device::Cpu).unwrap();
        let conv = Pointwise {
            weight: Tensor::from_vec(vec![1f32, 2.0, 1.0, 0.0], (2, 2), &Device::Cpu).unwrap(),
            bias: vec![0.5, -1.0],
        };
        let y = conv.forward(&x, true, None).unwrap();
        assert_eq!(y.dims(), &[1, 2, 2]);
        let y = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(y, vec![0.0, 1.0, 6.0, 5.0]);
        let r = conv.forward(&x, false, Some(&x)).unwrap();
        let r = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(r, vec![0.5, -1.0, 16.5, 15.0]);
    }

    fn safetensors_with(metadata: serde_json::Value) -> Vec<u8> {
        let header = serde_json::json!({ "__metadata__": metadata }).to_string();
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend(header.as_bytes());
        bytes
    }

    #[test]
    fn unsupported_architectures_are_refused() {
        let path = Path::new("model.safetensors");
        let arch = r#"[{"expand":1,"kernel":3,"stride":1,"in":32,"out":16,"skip":false}]"#;
        let ok = safetensors_with(serde_json::json!({
            "padding": "tf_same", "activation": "relu6", "architecture": arch
        }));
        assert_eq!(read_architecture(&ok, path).unwrap().len(), 1);
        for metadata in [
            serde_json::json!({"padding": "symmetric", "activation": "relu6", "architecture": arch}),
            serde_json::json!({"padding": "tf_same", "activation": "swish", "architecture": arch}),
            serde_json::json!({"padding": "tf_same", "activation": "relu6"}),
            serde_json::json!({"padding": "tf_same", "activation": "relu6", "architecture":
                r#"[{"expand":1,"kernel":3,"stride":2,"in":16,"out":16,"skip":true}]"#}),
        ] {
            assert!(
                read_architecture(&safetensors_with(metadata.clone()), path).is_err(),
                "{metadata}"
            );
        }
        assert!(read_architecture(&[1, 2, 3], path).is_err());
        assert!(read_architecture(&u64::MAX.to_le_bytes(), path).is_err());
    }
}
