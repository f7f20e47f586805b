//! Diagnostics that split the learned field's error into direction and speed: `cofl-true-speed`
//! rolls out the model's directions at the annotated speed `‖V*‖`, `cofl-true-direction` the
//! annotated directions at the model's speed. Both read the annotation (oracles, like `gt`); they
//! say which half of the field a training change must fix, they are not methods to deploy.

use std::time::Instant;

use anyhow::Result;
use cofl_rollout::{FlowField, RasterField};

use super::{Episode, Method, MethodEntry, MethodOutput, MethodSettings};
use crate::checkpoint::Checkpoint;

/// Which part of the field comes from the annotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrueHalf {
    /// `‖V*‖` with the model's direction.
    Speed,
    /// `V*/‖V*‖` with the model's speed.
    Direction,
}

/// The registry line of `cofl-true-speed`.
pub(super) const TRUE_SPEED: MethodEntry = MethodEntry {
    name: "cofl-true-speed",
    help: "diagnostic: the model's directions at the annotated speed (oracle)",
    options: "",
    needs_checkpoint: true,
    default: false,
    build: |ctx| {
        let c = ctx
            .checkpoint
            .ok_or_else(|| anyhow::anyhow!("method cofl-true-speed needs --checkpoint"))?;
        Ok(Box::new(OracleMix::new(c, ctx.settings, TrueHalf::Speed)))
    },
};

/// The registry line of `cofl-true-direction`.
pub(super) const TRUE_DIRECTION: MethodEntry = MethodEntry {
    name: "cofl-true-direction",
    help: "diagnostic: the annotated directions at the model's speed (oracle)",
    options: "",
    needs_checkpoint: true,
    default: false,
    build: |ctx| {
        let c = ctx
            .checkpoint
            .ok_or_else(|| anyhow::anyhow!("method cofl-true-direction needs --checkpoint"))?;
        Ok(Box::new(OracleMix::new(
            c,
            ctx.settings,
            TrueHalf::Direction,
        )))
    },
};

/// The model's field with one half replaced by the annotation's.
pub struct OracleMix<'a> {
    checkpoint: &'a Checkpoint,
    settings: MethodSettings,
    half: TrueHalf,
}

impl<'a> OracleMix<'a> {
    /// The diagnostic of `checkpoint` taking `half` from the annotation.
    pub fn new(checkpoint: &'a Checkpoint, settings: MethodSettings, half: TrueHalf) -> Self {
        Self {
            checkpoint,
            settings,
            half,
        }
    }
}

/// `model` with its speed or its direction taken from `truth` at the same points.
struct Mixed<M> {
    model: M,
    truth: RasterField,
    half: TrueHalf,
    scratch: Vec<[f64; 2]>,
}

/// `a`'s direction at `b`'s length (a zero `a` stays zero; the direction of the zero vector is
/// undefined).
fn with_length(dir: [f64; 2], len_of: [f64; 2]) -> [f64; 2] {
    let n = dir[0].hypot(dir[1]);
    if n <= 0.0 || !n.is_finite() {
        return [0.0, 0.0];
    }
    let l = len_of[0].hypot(len_of[1]);
    [dir[0] / n * l, dir[1] / n * l]
}

impl<M: FlowField> FlowField for Mixed<M> {
    fn query(&mut self, points: &[[f64; 2]], out: &mut [[f64; 2]]) -> cofl_rollout::Result<()> {
        self.model.query(points, out)?;
        self.scratch.resize(points.len(), [0.0; 2]);
        self.truth.query(points, &mut self.scratch)?;
        for (o, t) in out.iter_mut().zip(&self.scratch) {
            *o = match self.half {
                TrueHalf::Speed => with_length(*o, *t),
                TrueHalf::Direction => with_length(*t, *o),
            };
        }
        Ok(())
    }
}

impl Method for OracleMix<'_> {
    fn name(&self) -> &str {
        match self.half {
            TrueHalf::Speed => TRUE_SPEED.name,
            TrueHalf::Direction => TRUE_DIRECTION.name,
        }
    }
    fn display_name(&self) -> &str {
        match self.half {
            TrueHalf::Speed => "CoFL directions, true speed (oracle)",
            TrueHalf::Direction => "True directions, CoFL speed (oracle)",
        }
    }
    fn run(&mut self, ep: &Episode) -> Result<MethodOutput> {
        let t = Instant::now();
        let field = Mixed {
            model: self.checkpoint.field(&ep.image, &ep.instruction)?,
            truth: RasterField::new(ep.annotation.flow.view())?,
            half: self.half,
            scratch: Vec::new(),
        };
        super::cofl::roll_out_field(field, ep, &self.settings, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cofl_rollout::FnField;
    use ndarray::Array3;

    #[test]
    fn each_half_comes_from_its_source() {
        // Truth: (3, 4) everywhere (speed 5); model: (0, -2) (speed 2, pointing up).
        let truth = Array3::from_shape_fn((4, 4, 2), |(_, _, c)| if c == 0 { 3.0 } else { 4.0 });
        let mk = |half| Mixed {
            model: FnField(|_p: [f64; 2]| [0.0, -2.0]),
            truth: RasterField::new(truth.view()).unwrap(),
            half,
            scratch: Vec::new(),
        };
        let pts = [[0.3, 0.6], [0.9, 0.1]];
        let mut out = [[0.0; 2]; 2];
        mk(TrueHalf::Speed).query(&pts, &mut out).unwrap();
        for o in out {
            assert!(
                (o[0] - 0.0).abs() < 1e-12 && (o[1] + 5.0).abs() < 1e-12,
                "{o:?}"
            );
        }
        mk(TrueHalf::Direction).query(&pts, &mut out).unwrap();
        for o in out {
            assert!(
                (o[0] - 1.2).abs() < 1e-12 && (o[1] - 1.6).abs() < 1e-12,
                "{o:?}"
            );
        }
        assert_eq!(with_length([0.0, 0.0], [1.0, 1.0]), [0.0, 0.0]);
    }
}
