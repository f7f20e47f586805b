//! Offline lookup of a pinned model revision in the local Hugging Face cache.
//!
//! The layout is the one `huggingface_hub` writes:
//! `CACHE/models--ORG--NAME/snapshots/COMMIT/` holding the files, and `refs/BRANCH` holding the
//! commit a branch or tag name pointed to when it was downloaded. Nothing here touches the
//! network.

use std::path::{Path, PathBuf};

use super::SiglipError;

/// The hub repository of SigLIP 2 base at 224×224 pixels, patch 16.
pub const SIGLIP2_BASE_PATCH16_224: &str = "google/siglip2-base-patch16-224";

/// The Hugging Face hub cache directory: `$HF_HUB_CACHE`, else `$HF_HOME/hub`, else
/// `$XDG_CACHE_HOME/huggingface/hub`, else `~/.cache/huggingface/hub`.
pub fn hf_cache_dir() -> PathBuf {
    let env = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    if let Some(dir) = env("HF_HUB_CACHE") {
        return PathBuf::from(dir);
    }
    if let Some(home) = env("HF_HOME") {
        return PathBuf::from(home).join("hub");
    }
    if let Some(xdg) = env("XDG_CACHE_HOME") {
        return PathBuf::from(xdg).join("huggingface").join("hub");
    }
    let home = env("HOME")
        .or_else(|| env("USERPROFILE"))
        .map_or_else(|| PathBuf::from("."), PathBuf::from);
    home.join(".cache").join("huggingface").join("hub")
}

/// `models--ORG--NAME`, the cache folder of `repo_id`.
pub fn repo_folder_name(repo_id: &str) -> String {
    format!("models--{}", repo_id.replace('/', "--"))
}

fn is_commit_hash(revision: &str) -> bool {
    revision.len() == 40 && revision.bytes().all(|b| b.is_ascii_hexdigit())
}

fn has_weights(dir: &Path) -> bool {
    dir.join("config.json").is_file()
        && (dir.join("model.safetensors").is_file()
            || dir.join("model.safetensors.index.json").is_file())
}

/// Finds the snapshot of `repo_id` at `revision` (a commit hash, or a branch/tag name that the
/// cache's `refs/` resolves) under the cache directory `cache`, requiring `config.json` and
/// `model.safetensors` (or a sharded index) in it.
pub fn find_cached_snapshot_in(
    cache: &Path,
    repo_id: &str,
    revision: &str,
) -> Result<PathBuf, SiglipError> {
    let repo_dir = cache.join(repo_folder_name(repo_id));
    let commit = if is_commit_hash(revision) {
        Some(revision.to_ascii_lowercase())
    } else {
        std::fs::read_to_string(repo_dir.join("refs").join(revision))
            .ok()
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
    };
    let wanted = repo_dir
        .join("snapshots")
        .join(commit.as_deref().unwrap_or(revision));
    if has_weights(&wanted) {
        Ok(wanted)
    } else {
        Err(SiglipError::NotCached {
            repo: repo_id.to_string(),
            revision: revision.to_string(),
            cache: wanted,
        })
    }
}

/// [`find_cached_snapshot_in`] on the default cache directory ([`hf_cache_dir`]).
pub fn find_cached_snapshot(repo_id: &str, revision: &str) -> Result<PathBuf, SiglipError> {
    find_cached_snapshot_in(&hf_cache_dir(), repo_id, revision)
}
