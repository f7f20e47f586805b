//! SigLIP 2 vision and text towers with Hugging Face weight names.
