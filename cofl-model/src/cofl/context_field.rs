//! [`ContextField`]: the field of one (image, instruction) as the decoder answers it against a
//! context computed once, and the mean of several such fields (an ensemble of decoders, or a
//! field averaged with the field of the mirrored view).
//!
//! Mirroring follows `cofl_data::mirror`: a field computed on the view flipped left to right
//! (under the mirrored instruction) answers a query at `(u, v)` of the original view with its
//! velocity at `(1 − u, v)`, its `x` component negated. A field and its mirror averaged is exactly
//! mirror-equivariant.

use candle_core::{DType, Device, Result, Tensor};
use cofl_rollout::{FlowField, RolloutError};

use super::{PreparedContext, QueryDecoder};
use crate::nn::fused;

/// The most fields one mean may average.
pub const MAX_FIELD_MEMBERS: usize = 16;

/// One decoder against one prepared context.
#[derive(Debug, Clone)]
struct Member {
    decoder: QueryDecoder,
    prepared: PreparedContext,
    /// The context was computed on the view flipped left to right.
    mirrored: bool,
}

/// A [`FlowField`] answering point queries through the decoder against a context computed once
/// for one (image, instruction); points are sent in chunks of [`ContextField::chunk_size`]. A
/// [`ContextField::mean`] of several answers with the mean of their velocities.
#[derive(Debug, Clone)]
pub struct ContextField {
    /// At least one.
    members: Vec<Member>,
    chunk_size: usize,
}

impl ContextField {
    /// Default number of points per decoder call.
    pub const DEFAULT_CHUNK_SIZE: usize = 4096;

    /// context: (1, Nv, d) or (Nv, d).
    pub fn new(decoder: QueryDecoder, context: &Tensor) -> Result<Self> {
        Self::with_pixels(decoder, context, None)
    }

    /// [`Self::new`] with a pixel-aligned feature map (1, H, W, d) (see
    /// [`QueryDecoder::prepare_with_pixels`]).
    pub fn with_pixels(
        decoder: QueryDecoder,
        context: &Tensor,
        pixels: Option<&Tensor>,
    ) -> Result<Self> {
        let context = match context.rank() {
            2 => context.unsqueeze(0)?,
            3 if context.dim(0)? == 1 => context.clone(),
            _ => candle_core::bail!(
                "a context field needs one sample's context, got {:?}",
                context.shape()
            ),
        };
        let prepared = decoder.prepare_with_pixels(&context, pixels)?;
        Ok(Self {
            members: vec![Member {
                decoder,
                prepared,
                mirrored: false,
            }],
            chunk_size: Self::DEFAULT_CHUNK_SIZE,
        })
    }

    /// The mean of `fields`: at every point the mean of their velocities (each member of a mean
    /// counts once). The chunk size is the first field's. An error when there is none or more
    /// than [`MAX_FIELD_MEMBERS`] members in all.
    pub fn mean(fields: Vec<ContextField>) -> Result<Self> {
        let Some(chunk_size) = fields.first().map(|f| f.chunk_size) else {
            candle_core::bail!("a mean of fields needs at least one field");
        };
        let members: Vec<Member> = fields.into_iter().flat_map(|f| f.members).collect();
        if members.len() > MAX_FIELD_MEMBERS {
            candle_core::bail!(
                "a mean of fields averages at most {MAX_FIELD_MEMBERS}, not {}",
                members.len()
            );
        }
        Ok(Self {
            members,
            chunk_size,
        })
    }

    /// This field as the field of the mirrored view: the field computed on a view flipped left
    /// to right, read back on the original view (see the module docs). Mirroring twice gives the
    /// field back.
    pub fn mirrored(mut self) -> Self {
        for m in &mut self.members {
            m.mirrored = !m.mirrored;
        }
        self
    }

    /// How many fields this one averages (1 for a plain field).
    pub fn members(&self) -> usize {
        self.members.len()
    }

    /// Sets the number of points per decoder call (at least 1).
    pub fn with_chunk_size(mut self, chunk_size: usize) -> Self {
        self.chunk_size = chunk_size.max(1);
        self
    }

    /// Points per decoder call.
    pub fn chunk_size(&self) -> usize {
        self.chunk_size
    }

    /// The context C: (1, Nv, d) (of the first field of a mean).
    pub fn context(&self) -> &Tensor {
        &self.members[0].prepared.context
    }

    /// Velocities at `points` (normalized coordinates), one row per point.
    fn velocities(&self, points: &[[f64; 2]]) -> Result<Vec<[f64; 2]>> {
        let mut out = vec![[0.0f64; 2]; points.len()];
        for m in &self.members {
            let device: &Device = m.prepared.context.device();
            let sign = if m.mirrored { -1.0 } else { 1.0 };
            for (k, chunk) in points.chunks(self.chunk_size).enumerate() {
                let flat: Vec<f64> = chunk
                    .iter()
                    .flat_map(|p| [if m.mirrored { 1.0 - p[0] } else { p[0] }, p[1]])
                    .collect();
                let pts = Tensor::from_vec(flat, (1, chunk.len(), 2), device)?
                    .to_dtype(m.prepared.context.dtype())?;
                let v = m.decoder.forward_prepared(&pts, &m.prepared)?.velocity;
                let v = v.to_dtype(DType::F64)?.squeeze(0)?.to_vec2::<f64>()?;
                let rows = &mut out[k * self.chunk_size..k * self.chunk_size + chunk.len()];
                for (o, r) in rows.iter_mut().zip(v) {
                    o[0] += sign * r[0];
                    o[1] += r[1];
                }
            }
        }
        if self.members.len() > 1 {
            let n = self.members.len() as f64;
            for o in &mut out {
                o[0] /= n;
                o[1] /= n;
            }
        }
        Ok(out)
    }
}

impl FlowField for ContextField {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> cofl_rollout::Result<()> {
        if points.len() != out.len() {
            return Err(RolloutError::InvalidParameter(format!(
                "{} query points but an output buffer of {}",
                points.len(),
                out.len()
            )));
        }
        if points.is_empty() {
            return Ok(());
        }
        let v = fused::on_pool(|| self.velocities(points))
            .map_err(|e| RolloutError::Field(Box::new(e)))?;
        out.copy_from_slice(&v);
        Ok(())
    }
}
