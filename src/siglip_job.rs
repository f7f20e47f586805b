//! The `cofl siglip` job: run the SigLIP (2) towers of a checkpoint directory on saved inputs.

use std::path::Path;

use anyhow::Result;

/// Run the towers of `model` on the `pixel_values` and `input_ids` of `inputs`, write the
/// outputs to `out`, and return what `cofl siglip` prints: one `NAME [SHAPE]` line per tensor
/// written, then `wrote OUT` (newline-terminated lines).
pub fn run_siglip_report(model: &Path, inputs: &Path, out: &Path) -> Result<String> {
    let written = cofl_model::siglip::run_siglip(model, inputs, out)?;
    let mut text = String::new();
    for (name, shape) in written {
        text.push_str(&format!("{name} {shape:?}\n"));
    }
    text.push_str(&format!("wrote {}\n", out.display()));
    Ok(text)
}
