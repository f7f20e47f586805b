//! The run directory of `cofl train`, written so that a kill at any instant leaves a run that
//! resumes exactly:
//!
//! - **One writer.** [`RunLock`] holds `RUN/.lock` (the writer's PID) for the life of a run; a
//!   second `cofl train` on the same directory is refused while that process lives, and a lock
//!   left by a killed process is taken over.
//! - **Whole checkpoints.** Every checkpoint (at the end of each epoch, and inside long epochs
//!   every `--checkpoint-every` of training) (weights, optimiser, run files) is
//!   written into a staging directory, renamed in one step to `RUN/ckpt-STEP/`, and only then
//!   named by `state.json` (itself written atomically): `state.json` always names a complete
//!   checkpoint that matches it. The top-level `RUN/model.safetensors` and
//!   `RUN/optimizer.safetensors` are then replaced (one rename each) by hard links to that
//!   checkpoint's files, so the run directory stays a loadable checkpoint; resuming repairs them
//!   if a kill came in between. Older `ckpt-*` directories are removed.
//! - **`best/` by swap.** The best checkpoint is staged, the old one moved aside, the new one
//!   renamed into place; a kill between the two renames is repaired on the next open.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// The files a checkpoint must hold for a run to resume from it.
const REQUIRED: [&str; 2] = ["model.safetensors", "optimizer.safetensors"];

/// The lock of a run directory (`RUN/.lock`, removed on drop).
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

/// Whether process `pid` is alive (Linux: `/proc/PID` exists; elsewhere a lock is never taken
/// over).
fn alive(pid: u32) -> bool {
    if !Path::new("/proc").is_dir() {
        return true;
    }
    Path::new(&format!("/proc/{pid}")).exists()
}

impl RunLock {
    /// Take the lock of `out`, or fail with one line naming the process that holds it.
    pub fn take(out: &Path) -> Result<Self> {
        let path = out.join(".lock");
        for _ in 0..2 {
            match fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    use std::io::Write;
                    write!(f, "{}", std::process::id())
                        .with_context(|| format!("{}: cannot write", path.display()))?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = fs::read_to_string(&path)
                        .ok()
                        .and_then(|t| t.trim().parse::<u32>().ok());
                    match holder {
                        Some(pid) if pid != std::process::id() && alive(pid) => bail!(
                            "{}: another cofl train (process {pid}) is writing this run directory",
                            out.display()
                        ),
                        // A lock left by a killed run (or unreadable): take it over.
                        _ => fs::remove_file(&path)
                            .with_context(|| format!("{}: cannot remove", path.display()))?,
                    }
                }
                Err(e) => {
                    return Err(e).with_context(|| format!("{}: cannot create", path.display()));
                }
            }
        }
        bail!("{}: cannot take the lock", path.display())
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

/// The checkpoint directory name of step `step`.
pub fn checkpoint_name(step: usize) -> String {
    format!("ckpt-{step:09}")
}

fn remove_if_exists(p: &Path) -> Result<()> {
    if p.is_dir() {
        fs::remove_dir_all(p).with_context(|| format!("{}: cannot remove", p.display()))?;
    } else if p.exists() {
        fs::remove_file(p).with_context(|| format!("{}: cannot remove", p.display()))?;
    }
    Ok(())
}

/// Write a whole checkpoint with `write(dir)` into `out/NAME` (staged, then one rename): after
/// it returns, `out/NAME` is complete. The caller then commits it by writing `state.json`.
pub fn stage_checkpoint(
    out: &Path,
    name: &str,
    write: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    let stage = out.join(".ckpt-partial");
    remove_if_exists(&stage)?;
    fs::create_dir_all(&stage).with_context(|| format!("{}: cannot create", stage.display()))?;
    write(&stage)?;
    let dir = out.join(name);
    remove_if_exists(&dir)?;
    fs::rename(&stage, &dir).with_context(|| format!("{}: cannot rename", dir.display()))
}

/// After `state.json` names checkpoint `name`: replace the top-level copies of its files (the
/// weights, the optimiser state, `config.json`, …) by links to them (one rename each) and remove
/// every other `ckpt-*` directory and staging leftover.
pub fn publish_checkpoint(out: &Path, name: &str) -> Result<()> {
    let dir = out.join(name);
    let files = fs::read_dir(&dir).with_context(|| format!("{}: cannot read", dir.display()))?;
    for e in files.flatten().filter(|e| e.path().is_file()) {
        let f = e.file_name().to_string_lossy().into_owned();
        let src = e.path();
        let tmp = out.join(format!(".{f}.partial"));
        remove_if_exists(&tmp)?;
        if fs::hard_link(&src, &tmp).is_err() {
            fs::copy(&src, &tmp).with_context(|| format!("{}: cannot write", tmp.display()))?;
        }
        let dst = out.join(&f);
        fs::rename(&tmp, &dst).with_context(|| format!("{}: cannot rename", dst.display()))?;
    }
    for e in fs::read_dir(out)
        .with_context(|| format!("{}: cannot read", out.display()))?
        .flatten()
    {
        let n = e.file_name().to_string_lossy().into_owned();
        if (n.starts_with("ckpt-") && n != name) || n == ".ckpt-partial" {
            remove_if_exists(&e.path())?;
        }
    }
    Ok(())
}

/// The directory a run resumes from: `out/NAME` when `state.json` names a checkpoint (repairing
/// the published files), `out` itself for runs written before checkpoints had directories. The
/// weights and the optimiser state must both be there: a run without its optimiser state cannot
/// resume exactly and is refused.
pub fn resume_dir(out: &Path, checkpoint: Option<&str>) -> Result<PathBuf> {
    let dir = match checkpoint {
        Some(name) => {
            let d = out.join(name);
            if !d.is_dir() {
                bail!(
                    "{}: state.json names checkpoint {name}, which is missing; the run cannot resume",
                    out.display()
                );
            }
            d
        }
        None => out.to_path_buf(),
    };
    for f in REQUIRED {
        if !dir.join(f).is_file() {
            bail!(
                "{}: missing; the run cannot resume exactly (use a new --out)",
                dir.join(f).display()
            );
        }
        check_safetensors(&dir.join(f))?;
    }
    if let Some(name) = checkpoint {
        publish_checkpoint(out, name)?;
    }
    Ok(dir)
}

/// The published checkpoint file that `out` holds (`model.safetensors` or
/// `optimizer.safetensors`), if any. These are only published after `state.json` commits a
/// checkpoint, so one without `state.json` means the state was lost: such a run is refused rather
/// than silently restarted. (A `ckpt-*` directory alone may be the first checkpoint of a run killed
/// before its commit, and is not a reason to refuse.)
pub fn orphan_checkpoint(out: &Path) -> Option<String> {
    REQUIRED
        .iter()
        .find(|f| out.join(f).exists())
        .map(|f| out.join(f).display().to_string())
}

/// Largest safetensors header read by [`check_safetensors`], bytes.
const MAX_SAFETENSORS_HEADER: u64 = 100 << 20;

/// Check that `path` is a whole safetensors file (its header parses and its tensors' data ends
/// exactly at the end of the file), with one error line naming the file: a truncated or foreign
/// checkpoint file is refused before a trainer reads it.
pub fn check_safetensors(path: &Path) -> Result<()> {
    use std::io::Read;
    let bad =
        |why: &str| anyhow::anyhow!("{}: not a whole safetensors file ({why})", path.display());
    let mut f = fs::File::open(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let len = f
        .metadata()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .len();
    let mut n = [0u8; 8];
    f.read_exact(&mut n)
        .map_err(|_| bad("shorter than its header length"))?;
    let n = u64::from_le_bytes(n);
    if n > MAX_SAFETENSORS_HEADER || n > len - 8 {
        return Err(bad("invalid header length"));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header)
        .map_err(|_| bad("truncated header"))?;
    let map: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&header).map_err(|_| bad("unreadable header"))?;
    let mut end = 0u64;
    for (name, t) in &map {
        if name == "__metadata__" {
            continue;
        }
        let stop = t
            .get("data_offsets")
            .and_then(|o| o.get(1))
            .and_then(serde_json::Value::as_u64)
            .ok_or_else(|| bad("a tensor without data offsets"))?;
        end = end.max(stop);
    }
    if end.checked_add(8 + n) != Some(len) {
        return Err(bad("truncated tensor data"));
    }
    Ok(())
}

/// Replace `out/best` by a checkpoint written with `write(dir)`: staged, the old one moved
/// aside, the new one renamed in, the old one removed.
pub fn save_best(out: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let (best, stage, old) = (
        out.join("best"),
        out.join(".best-partial"),
        out.join(".best-old"),
    );
    remove_if_exists(&stage)?;
    fs::create_dir_all(&stage).with_context(|| format!("{}: cannot create", stage.display()))?;
    write(&stage)?;
    remove_if_exists(&old)?;
    if best.exists() {
        fs::rename(&best, &old).with_context(|| format!("{}: cannot rename", best.display()))?;
    }
    fs::rename(&stage, &best).with_context(|| format!("{}: cannot rename", best.display()))?;
    remove_if_exists(&old)
}

/// Undo a kill inside [`save_best`]: a missing `best/` with its old copy aside is put back.
pub fn repair_best(out: &Path) -> Result<()> {
    let (best, old) = (out.join("best"), out.join(".best-old"));
    if !best.exists() && old.is_dir() {
        fs::rename(&old, &best).with_context(|| format!("{}: cannot rename", best.display()))?;
    }
    remove_if_exists(&out.join(".best-partial"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cofl-run-dir-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    /// A whole (tensor-less) safetensors file whose metadata holds `tag`.
    fn st(tag: &str) -> String {
        let header = format!("{{\"__metadata__\":{{\"tag\":\"{tag}\"}}}}");
        let n = (header.len() as u64).to_le_bytes();
        String::from_utf8(n.to_vec()).unwrap() + &header
    }

    fn write_files(tag: &str) -> impl FnOnce(&Path) -> Result<()> + '_ {
        move |d: &Path| {
            for f in REQUIRED {
                fs::write(d.join(f), st(tag))?;
            }
            Ok(())
        }
    }

    #[test]
    fn a_lock_is_exclusive_while_its_process_lives_and_taken_over_after() {
        let d = scratch("lock");
        let lock = RunLock::take(&d).unwrap();
        // Our own PID holds it: a second take in this process would be a programming error, so
        // simulate another live process with PID 1 (init is always alive).
        drop(lock);
        fs::write(d.join(".lock"), "1").unwrap();
        let e = RunLock::take(&d).unwrap_err().to_string();
        assert!(e.contains("process 1"), "{e}");
        // A dead holder (no such PID) is taken over.
        fs::write(d.join(".lock"), "4000000000").unwrap();
        let l = RunLock::take(&d).unwrap();
        assert_eq!(
            fs::read_to_string(d.join(".lock")).unwrap(),
            std::process::id().to_string()
        );
        drop(l);
        assert!(!d.join(".lock").exists());
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn checkpoints_are_whole_and_published_after_the_commit() {
        let d = scratch("ckpt");
        stage_checkpoint(&d, &checkpoint_name(10), write_files("a")).unwrap();
        publish_checkpoint(&d, &checkpoint_name(10)).unwrap();
        // A kill after staging step 20 but before state.json named it: resume uses step 10.
        stage_checkpoint(&d, &checkpoint_name(20), write_files("b")).unwrap();
        let r = resume_dir(&d, Some(&checkpoint_name(10))).unwrap();
        assert_eq!(
            fs::read_to_string(r.join("model.safetensors")).unwrap(),
            st("a")
        );
        assert_eq!(
            fs::read_to_string(d.join("model.safetensors")).unwrap(),
            st("a")
        );
        assert!(
            !d.join(checkpoint_name(20)).exists(),
            "the uncommitted one is removed"
        );
        // A kill after the commit but before publishing: resume publishes step 20's files.
        stage_checkpoint(&d, &checkpoint_name(20), write_files("b")).unwrap();
        let r = resume_dir(&d, Some(&checkpoint_name(20))).unwrap();
        assert_eq!(
            fs::read_to_string(r.join("optimizer.safetensors")).unwrap(),
            st("b")
        );
        assert_eq!(
            fs::read_to_string(d.join("optimizer.safetensors")).unwrap(),
            st("b")
        );
        assert!(!d.join(checkpoint_name(10)).exists());
        // A truncated checkpoint file is refused, naming it.
        let opt = d.join(checkpoint_name(20)).join("optimizer.safetensors");
        let whole = fs::read(&opt).unwrap();
        fs::write(&opt, &whole[..whole.len() - 3]).unwrap();
        let e = resume_dir(&d, Some(&checkpoint_name(20)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("optimizer.safetensors: not a whole"), "{e}");
        fs::write(&opt, &whole[..5]).unwrap();
        assert!(resume_dir(&d, Some(&checkpoint_name(20))).is_err());
        fs::write(&opt, &whole).unwrap();
        // A checkpoint without its optimiser state, or a missing one, is refused.
        fs::remove_file(d.join(checkpoint_name(20)).join("optimizer.safetensors")).unwrap();
        let e = resume_dir(&d, Some(&checkpoint_name(20)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("optimizer.safetensors"), "{e}");
        assert!(resume_dir(&d, Some("ckpt-missing")).is_err());
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn best_is_swapped_and_repaired() {
        let d = scratch("best");
        save_best(&d, write_files("1")).unwrap();
        save_best(&d, write_files("2")).unwrap();
        assert_eq!(
            fs::read_to_string(d.join("best/model.safetensors")).unwrap(),
            st("2")
        );
        // A kill between the two renames: best/ is gone, its old copy aside.
        fs::rename(d.join("best"), d.join(".best-old")).unwrap();
        repair_best(&d).unwrap();
        assert_eq!(
            fs::read_to_string(d.join("best/model.safetensors")).unwrap(),
            st("2")
        );
        fs::remove_dir_all(&d).unwrap();
    }
}
