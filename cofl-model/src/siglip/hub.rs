//! Hugging Face hub ids (`google/siglip2-base-patch16-224`, optionally `@REVISION`) resolved to a
//! local snapshot directory through the `hf-hub` crate: the local cache first (the layout
//! `huggingface_hub` writes, `CACHE/models--ORG--NAME/{refs,snapshots}`), then — unless
//! `HF_HUB_OFFLINE` is set — a download into that cache with a progress bar.

use std::path::{Path, PathBuf};

use hf_hub::{Cache, Repo, RepoType};

use super::SiglipError;

/// The hub repository of SigLIP 2 base at 224×224 pixels, patch 16.
pub const SIGLIP2_BASE_PATCH16_224: &str = "google/siglip2-base-patch16-224";

/// Files a SigLIP snapshot must hold.
pub const REQUIRED_FILES: [&str; 2] = ["config.json", "model.safetensors"];

/// Files fetched when the repository has them.
pub const OPTIONAL_FILES: [&str; 1] = ["tokenizer.json"];

/// A hub model id with its revision (a branch, tag or commit; `main` when not given).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HubId {
    /// `ORG/NAME`.
    pub repo: String,
    /// Branch, tag or 40-hex commit.
    pub revision: String,
}

impl HubId {
    /// Parses `ORG/NAME` or `ORG/NAME@REVISION` (each part of letters, digits, `-`, `_`, `.`;
    /// at most 96 characters per part, as the hub allows). `None` for anything else.
    pub fn parse(spec: &str) -> Option<Self> {
        let (repo, revision) = match spec.split_once('@') {
            Some((r, rev)) => (r, rev),
            None => (spec, "main"),
        };
        let part_ok = |p: &str| {
            !p.is_empty()
                && p.len() <= 96
                && !p.starts_with('.')
                && p.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
        };
        let (org, name) = repo.split_once('/')?;
        let rev_ok = !revision.is_empty()
            && revision.len() <= 128
            && revision
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'/'));
        (part_ok(org) && part_ok(name) && rev_ok).then(|| Self {
            repo: repo.to_string(),
            revision: revision.to_string(),
        })
    }

    fn hf_repo(&self) -> Repo {
        Repo::with_revision(self.repo.clone(), RepoType::Model, self.revision.clone())
    }

    fn is_commit(&self) -> bool {
        self.revision.len() == 40 && self.revision.bytes().all(|b| b.is_ascii_hexdigit())
    }
}

/// The hub cache directory: `$HF_HUB_CACHE` when set, else hf-hub's own choice (`$HF_HOME/hub`,
/// else `~/.cache/huggingface/hub`).
pub fn hf_cache_dir() -> PathBuf {
    match std::env::var_os("HF_HUB_CACHE").filter(|v| !v.is_empty()) {
        Some(dir) => PathBuf::from(dir),
        None => Cache::from_env().path().clone(),
    }
}

/// Whether `HF_HUB_OFFLINE` asks for no network (`1`, `true`, `yes`, `on`).
pub fn is_offline() -> bool {
    std::env::var("HF_HUB_OFFLINE").is_ok_and(|v| {
        matches!(
            v.trim().to_ascii_lowercase().as_str(),
            "1" | "true" | "yes" | "on"
        )
    })
}

/// The snapshot directory of `id` in the cache directory `cache_dir` holding every
/// [`REQUIRED_FILES`] entry. Branch and tag names resolve through hf-hub's cache (`refs/`); a
/// commit names its snapshot directly.
pub fn cached_snapshot(cache_dir: &Path, id: &HubId) -> Result<PathBuf, SiglipError> {
    let cache = Cache::new(cache_dir.to_path_buf());
    let not_cached = |looked: PathBuf| SiglipError::NotCached {
        repo: id.repo.clone(),
        revision: id.revision.clone(),
        cache: looked,
    };
    let repo_dir = cache.path().join(id.hf_repo().folder_name());
    if id.is_commit() {
        let dir = repo_dir
            .join("snapshots")
            .join(id.revision.to_ascii_lowercase());
        return if REQUIRED_FILES.iter().all(|f| dir.join(f).is_file()) {
            Ok(dir)
        } else {
            Err(not_cached(dir))
        };
    }
    let repo = cache.repo(id.hf_repo());
    let mut dir = None;
    for f in REQUIRED_FILES {
        let path = repo
            .get(f)
            .ok_or_else(|| not_cached(repo_dir.join("refs").join(&id.revision)))?;
        dir = path.parent().map(Path::to_path_buf);
    }
    dir.ok_or_else(|| not_cached(repo_dir))
}

/// Downloads the snapshot of `id` into the cache directory `cache_dir` with hf-hub's progress
/// bars and returns its directory.
pub fn download_snapshot(cache_dir: &Path, id: &HubId) -> Result<PathBuf, SiglipError> {
    let failed = |e: hf_hub::api::sync::ApiError| SiglipError::Download {
        repo: id.repo.clone(),
        message: e.to_string(),
    };
    let api = hf_hub::api::sync::ApiBuilder::from_cache(Cache::new(cache_dir.to_path_buf()))
        .with_progress(true)
        .build()
        .map_err(failed)?;
    let repo = api.repo(id.hf_repo());
    let mut dir = None;
    for f in REQUIRED_FILES {
        dir = repo.get(f).map_err(failed)?.parent().map(Path::to_path_buf);
    }
    for f in OPTIONAL_FILES {
        // A repository without a tokenizer is still a model; its absence shows at load.
        let _ = repo.get(f);
    }
    dir.ok_or_else(|| SiglipError::Download {
        repo: id.repo.clone(),
        message: "no snapshot directory".into(),
    })
}

/// A SigLIP model given as a directory, or as a hub id resolved in the cache directory
/// `cache_dir` (downloaded into it unless `offline`).
pub fn resolve_in(spec: &Path, cache_dir: &Path, offline: bool) -> Result<PathBuf, SiglipError> {
    if spec.is_dir() {
        return Ok(spec.to_path_buf());
    }
    let Some(id) = spec.to_str().and_then(HubId::parse) else {
        return Err(SiglipError::NotAModel {
            path: spec.to_path_buf(),
        });
    };
    match cached_snapshot(cache_dir, &id) {
        Ok(dir) => Ok(dir),
        Err(e) if offline => Err(e),
        Err(_) => download_snapshot(cache_dir, &id),
    }
}

/// [`resolve_in`] with the environment's cache ([`hf_cache_dir`]) and `HF_HUB_OFFLINE`.
pub fn resolve(spec: &Path) -> Result<PathBuf, SiglipError> {
    resolve_in(spec, &hf_cache_dir(), is_offline())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hub_ids_parse_with_and_without_revision() {
        assert_eq!(
            HubId::parse("google/siglip2-base-patch16-224"),
            Some(HubId {
                repo: "google/siglip2-base-patch16-224".into(),
                revision: "main".into()
            })
        );
        assert_eq!(
            HubId::parse("org/name@v1.0").map(|i| i.revision),
            Some("v1.0".into())
        );
        for bad in [
            "",
            "name",
            "/name",
            "org/",
            "a/b/c",
            "org/na me",
            "org/name@",
            "../x",
            "org/..",
        ] {
            assert_eq!(HubId::parse(bad), None, "{bad:?}");
        }
    }
}
