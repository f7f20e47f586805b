//! Output directories of the dataset commands: which process a staging directory belongs to (and
//! removing the stages of dead ones), and
//! output datasets written whole (a hidden sibling stage renamed onto `--out` at the end).

use std::fs;
use std::path::{Path, PathBuf};

use crate::error::{DataError, Result, io_err};

/// Whether `pid` is a live process of this program: `/proc/PID` must be a process (not a thread
/// id, which `/proc` also answers for) running the same executable name as this one, so that a
/// PID reused by another program after a kill does not keep a stale stage alive. Off Linux (no
/// `/proc`) every PID counts as alive.
pub fn process_alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    if !Path::new("/proc").is_dir() {
        return true;
    }
    let Ok(status) = fs::read_to_string(format!("/proc/{pid}/status")) else {
        return false;
    };
    // A killed process stays a zombie (state Z, or X while it is reaped) until its parent waits
    // for it, which `timeout -s KILL` does not: it is gone all the same.
    let state = status
        .lines()
        .find_map(|l| l.strip_prefix("State:"))
        .map(str::trim_start);
    if state.is_some_and(|s| s.starts_with('Z') || s.starts_with('X')) {
        return false;
    }
    let tgid = status
        .lines()
        .find_map(|l| l.strip_prefix("Tgid:"))
        .and_then(|v| v.trim().parse::<u32>().ok());
    if tgid != Some(pid) {
        return false;
    }
    let comm = |p: &str| {
        fs::read_to_string(format!("/proc/{p}/comm"))
            .ok()
            .map(|s| s.trim().to_string())
    };
    match (comm(&pid.to_string()), comm("self")) {
        (Some(a), Some(b)) => a == b,
        _ => true,
    }
}

/// Remove the staging directories (`.ID.partial-PID`) that a killed synthesis left behind: those
/// whose process is gone.
pub(crate) fn remove_stale_stages(scenes: &Path) -> Result<()> {
    for e in fs::read_dir(scenes)
        .map_err(|e| io_err(scenes, e))?
        .flatten()
    {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix('.')
            .and_then(|n| n.rsplit_once(".partial-"))
            .and_then(|(_, pid)| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if !process_alive(pid) {
            fs::remove_dir_all(e.path()).map_err(|err| io_err(&e.path(), err))?;
        }
    }
    Ok(())
}

/// A new dataset directory `out` written whole: everything goes into a hidden sibling stage
/// (`.NAME.partial-PID`), renamed onto `out` by [`StagedOut::commit`]; dropped uncommitted, the
/// stage is removed, so a failed command leaves `out` as it was.
#[derive(Debug)]
pub(crate) struct StagedOut {
    stage: PathBuf,
    out: PathBuf,
    committed: bool,
}

impl StagedOut {
    /// Begin writing `out`, which must not exist or be an empty directory (`what` names the
    /// command in the error: `data merge`, `data import`).
    pub(crate) fn begin(out: &Path, what: &str) -> Result<Self> {
        if out.exists() {
            let empty = fs::read_dir(out)
                .map(|mut rd| rd.next().is_none())
                .unwrap_or(false);
            if !out.is_dir() || !empty {
                return Err(DataError::Config(format!(
                    "--out {}: already exists and is not an empty directory ({what} writes a new dataset, it never adds to one); use a new --out directory",
                    out.display()
                )));
            }
        }
        let name = out.file_name().ok_or_else(|| {
            DataError::Config(format!(
                "--out {}: must name a directory (not . or /)",
                out.display()
            ))
        })?;
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !parent.is_dir() {
            return Err(DataError::Config(format!(
                "--out {}: its parent directory does not exist",
                out.display()
            )));
        }
        let stage = parent.join(format!(
            ".{}.partial-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        if stage.exists() {
            fs::remove_dir_all(&stage).map_err(|e| io_err(&stage, e))?;
        }
        fs::create_dir_all(&stage).map_err(|e| io_err(&stage, e))?;
        Ok(Self {
            stage,
            out: out.to_path_buf(),
            committed: false,
        })
    }

    /// The directory to write into.
    pub(crate) fn path(&self) -> &Path {
        &self.stage
    }

    /// Move the stage onto `out` (an empty `out` is replaced).
    pub(crate) fn commit(mut self) -> Result<()> {
        if self.out.is_dir() {
            fs::remove_dir(&self.out).map_err(|e| io_err(&self.out, e))?;
        }
        fs::rename(&self.stage, &self.out).map_err(|e| io_err(&self.out, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for StagedOut {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.stage);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_alive_and_a_thread_id_or_missing_pid_is_not() {
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(4_000_000_000));
        if Path::new("/proc/self/task").is_dir() {
            // A thread of this process answers at /proc/TID but is not a process.
            let (tx, rx) = std::sync::mpsc::channel();
            let h = std::thread::spawn(move || {
                let tid = fs::read_link("/proc/thread-self")
                    .ok()
                    .and_then(|p| p.file_name()?.to_str()?.parse::<u32>().ok());
                tx.send(tid).unwrap();
                std::thread::sleep(std::time::Duration::from_millis(200));
            });
            if let Some(tid) = rx.recv().unwrap() {
                assert!(Path::new(&format!("/proc/{tid}")).exists());
                assert!(!process_alive(tid));
            }
            h.join().unwrap();
        }
    }

    /// A killed process that nobody has reaped yet (a zombie of this same program) is gone.
    #[test]
    fn an_unreaped_process_of_this_program_is_not_alive() {
        if !Path::new("/proc/self/status").is_file() {
            return;
        }
        // This test binary, run again, lists its tests and exits: same program name.
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .arg("--list")
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let pid = child.id();
        let status = format!("/proc/{pid}/status");
        let mut zombie = false;
        for _ in 0..500 {
            let s = fs::read_to_string(&status).unwrap_or_default();
            if s.lines()
                .any(|l| l.starts_with("State:") && l.contains('Z'))
            {
                zombie = true;
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(zombie, "the child exited within 5 s and was not reaped");
        assert!(!process_alive(pid));
        child.wait().unwrap();
    }

    #[test]
    fn a_staged_output_appears_whole_or_not_at_all() {
        let d = std::env::temp_dir().join(format!("cofl-outdir-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        let out = d.join("ds");
        {
            let s = StagedOut::begin(&out, "test").unwrap();
            fs::write(s.path().join("f"), "x").unwrap();
        }
        assert!(!out.exists(), "dropped uncommitted: nothing left");
        assert_eq!(fs::read_dir(&d).unwrap().count(), 0, "no stage left");
        let s = StagedOut::begin(&out, "test").unwrap();
        fs::write(s.path().join("f"), "x").unwrap();
        s.commit().unwrap();
        assert_eq!(fs::read_to_string(out.join("f")).unwrap(), "x");
        let e = StagedOut::begin(&out, "test").unwrap_err().to_string();
        assert!(e.starts_with("--out ") && e.contains("not an empty"), "{e}");
        fs::remove_dir_all(&d).unwrap();
    }
}
