//! Files users hand us and files we hand back: label PNGs, `.npy` rasters, JSON, and output
//! directories that appear complete or not at all.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::{DynamicImage, ImageReader};
use ndarray::{Array2, ArrayBase, Data, Dimension};
use ndarray_npy::{ReadableElement, WritableElement};

use cofl_annotate::MAX_PIXELS;

/// The one line a command prints for `e`: each cause of the chain by its first line (a
/// backtrace a library attached under `RUST_BACKTRACE` is dropped), joined by `": "`.
pub fn error_line(e: &anyhow::Error) -> String {
    e.chain()
        .filter_map(|c| {
            let s = c.to_string();
            s.lines()
                .map(str::trim)
                .find(|l| !l.is_empty())
                .map(str::to_owned)
        })
        .collect::<Vec<_>>()
        .join(": ")
}

/// Read a semantic map: an 8- or 16-bit grayscale PNG whose pixel values are label indices.
///
/// Errors (one line, naming the file): unreadable or not an image, larger than
/// [`MAX_PIXELS`] (checked before decoding), or not single-channel grayscale.
pub fn read_label_png(path: &Path) -> Result<Array2<u16>> {
    let reader = ImageReader::open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| anyhow::anyhow!("{}: not a readable image ({e})", path.display()))?;
    let (w, h) = (w as usize, h as usize);
    if w * h > MAX_PIXELS {
        bail!(
            "{}: image is {w}x{h} pixels, more than the limit of 4096x4096",
            path.display()
        );
    }
    let img = ImageReader::open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .decode()
        .map_err(|e| anyhow::anyhow!("{}: cannot decode image ({e})", path.display()))?;
    let data: Vec<u16> = match img {
        DynamicImage::ImageLuma8(g) => g.into_raw().into_iter().map(u16::from).collect(),
        DynamicImage::ImageLuma16(g) => g.into_raw(),
        other => bail!(
            "{}: a {:?} image is not a label map; expected an 8- or 16-bit grayscale PNG whose \
             pixel values are label indices",
            path.display(),
            other.color()
        ),
    };
    Ok(Array2::from_shape_vec((h, w), data).expect("decoded buffer has h*w pixels"))
}

/// Read an RGB image (any format the `image` crate decodes, alpha dropped); its size is checked
/// against [`MAX_PIXELS`] from the header, before decoding.
pub fn read_rgb(path: &Path) -> Result<image::RgbImage> {
    let (w, h) = ImageReader::open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .into_dimensions()
        .map_err(|e| anyhow::anyhow!("{}: not a readable image ({e})", path.display()))?;
    if (w as usize) * (h as usize) > MAX_PIXELS {
        bail!(
            "{}: image is {w}x{h} pixels, more than the limit of 4096x4096",
            path.display()
        );
    }
    let img = ImageReader::open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .decode()
        .map_err(|e| anyhow::anyhow!("{}: cannot decode image ({e})", path.display()))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w * h > MAX_PIXELS {
        bail!(
            "{}: image is {w}x{h} pixels, more than the limit of 4096x4096",
            path.display()
        );
    }
    Ok(img.to_rgb8())
}

/// Read an `.npy` file into an array of the requested element type and dimensionality; errors name
/// the file and say what was expected.
pub fn read_npy<A: ReadableElement, D: Dimension>(
    path: &Path,
    what: &str,
) -> Result<ndarray::Array<A, D>> {
    check_npy_size(path)?;
    ndarray_npy::read_npy(path)
        .map_err(|e| anyhow::anyhow!("{}: cannot read {what} ({e})", path.display()))
}

/// Refuse an `.npy` file whose header declares more data than the file holds, before anything
/// is allocated for it (a header of a few bytes can declare terabytes). Files that are not
/// `.npy`, or whose header this check cannot read, are left to the reader's own errors.
pub fn check_npy_size(path: &Path) -> Result<()> {
    use std::io::Read;
    let mut f = fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let file_len = f.metadata().map(|m| m.len()).unwrap_or(u64::MAX);
    let mut head = vec![0u8; 4096];
    let n = f.read(&mut head).unwrap_or(0);
    head.truncate(n);
    if n < 10 || &head[..6] != b"\x93NUMPY" {
        return Ok(());
    }
    let (len, start) = match head[6] {
        1 => (usize::from(u16::from_le_bytes([head[8], head[9]])), 10),
        _ if n >= 12 => (
            u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as usize,
            12,
        ),
        _ => return Ok(()),
    };
    let Some(text) = head
        .get(start..start + len)
        .and_then(|h| std::str::from_utf8(h).ok())
    else {
        return Ok(());
    };
    let item: u64 = text
        .split("'descr'")
        .nth(1)
        .and_then(|r| r.split('\'').nth(1))
        .and_then(|d| d.trim_start_matches(['<', '>', '|', '=']).get(1..))
        .and_then(|bytes| bytes.parse().ok())
        .unwrap_or(1);
    let Some(shape) = text
        .split("'shape'")
        .nth(1)
        .and_then(|r| r.split_once('('))
        .and_then(|(_, r)| r.split_once(')'))
        .map(|(dims, _)| dims)
    else {
        return Ok(());
    };
    let mut bytes = item;
    for d in shape.split(',').map(str::trim).filter(|d| !d.is_empty()) {
        let Ok(d) = d.parse::<u64>() else {
            return Ok(());
        };
        bytes = bytes.saturating_mul(d);
    }
    let data = file_len.saturating_sub((start + len) as u64);
    if bytes > data {
        bail!(
            "{}: the .npy header declares shape ({shape}) = {bytes} bytes, but the file holds {data}",
            path.display()
        );
    }
    Ok(())
}

/// An output directory filled in a hidden staging directory next to it and moved into place by
/// [`StagedDir::commit`]; dropped without commit, it leaves nothing behind.
#[derive(Debug)]
pub struct StagedDir {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Start staging for `target` (created on commit; an existing directory keeps files this run
    /// does not write).
    pub fn new(target: &Path) -> Result<Self> {
        if target.exists() && !target.is_dir() {
            bail!("{}: exists and is not a directory", target.display());
        }
        let staging = staging_path(target)?;
        if staging.exists() {
            fs::remove_dir_all(&staging).ok();
        }
        fs::create_dir(&staging)
            .with_context(|| format!("{}: cannot create directory", staging.display()))?;
        Ok(Self {
            target: target.to_path_buf(),
            staging,
            committed: false,
        })
    }

    /// Where to write `file` during staging.
    pub fn path(&self, file: &str) -> PathBuf {
        self.staging.join(file)
    }

    /// The final directory.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Write an array as `.npy` into the staging directory.
    pub fn write_npy<A, S, D>(&self, file: &str, array: &ArrayBase<S, D>) -> Result<()>
    where
        A: WritableElement,
        S: Data<Elem = A>,
        D: Dimension,
    {
        let p = self.path(file);
        ndarray_npy::write_npy(&p, array)
            .with_context(|| format!("{}: cannot write", self.target.join(file).display()))
    }

    /// Write text into the staging directory.
    pub fn write_text(&self, file: &str, text: &str) -> Result<()> {
        fs::write(self.path(file), text)
            .with_context(|| format!("{}: cannot write", self.target.join(file).display()))
    }

    /// Move everything into the target directory, after removing from it the files named in
    /// `owned` that this run did not write (an earlier run's `trajectory.npy`, say), so that the
    /// directory never mixes two runs' outputs.
    pub fn commit_owning(self, owned: &[&str]) -> Result<PathBuf> {
        for f in owned {
            let old = self.target.join(f);
            if !self.path(f).exists() && old.is_file() {
                fs::remove_file(&old).with_context(|| {
                    format!("{}: cannot remove the previous run's file", old.display())
                })?;
            }
        }
        self.commit()
    }

    /// Move everything into the target directory.
    pub fn commit(mut self) -> Result<PathBuf> {
        if !self.target.exists() {
            fs::rename(&self.staging, &self.target).with_context(|| {
                format!("{}: cannot move output into place", self.target.display())
            })?;
        } else {
            for entry in fs::read_dir(&self.staging)
                .with_context(|| format!("{}: cannot list", self.staging.display()))?
            {
                let entry = entry?;
                let dst = self.target.join(entry.file_name());
                fs::rename(entry.path(), &dst)
                    .with_context(|| format!("{}: cannot move into place", dst.display()))?;
            }
            fs::remove_dir_all(&self.staging).ok();
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            fs::remove_dir_all(&self.staging).ok();
        }
    }
}

/// The hidden sibling `.<name>.partial-<pid>` of `path` where it is staged before the final
/// rename; its parent directory is created.
fn staging_path(path: &Path) -> Result<PathBuf> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    fs::create_dir_all(&parent)
        .with_context(|| format!("{}: cannot create directory", parent.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    Ok(parent.join(format!(".{name}.partial-{}", std::process::id())))
}

/// The nearest existing ancestor of `path` (itself excluded), `.` for a bare file name.
fn nearest_existing_ancestor(path: &Path) -> PathBuf {
    let mut a = path.parent();
    while let Some(p) = a {
        if p.as_os_str().is_empty() {
            break;
        }
        if p.exists() {
            return p.to_path_buf();
        }
        a = p.parent();
    }
    PathBuf::from(".")
}

/// Check, before any work, that `path` can be created or replaced (`flag` names it in the
/// error): `dir` says whether it is an output directory or file; an existing one must be of that
/// kind, and its nearest existing ancestor must be a directory this process can write in (probed
/// with a temporary file, removed at once). Nothing is left behind.
pub fn check_output(flag: &str, path: &Path, dir: bool) -> Result<()> {
    if path.exists() {
        if dir && !path.is_dir() {
            bail!("{flag} {}: exists and is not a directory", path.display());
        }
        if !dir && path.is_dir() {
            bail!("{flag} {}: is a directory", path.display());
        }
    }
    let at = if dir && path.is_dir() {
        path.to_path_buf()
    } else {
        nearest_existing_ancestor(path)
    };
    if !at.is_dir() {
        bail!(
            "{flag} {}: {} is not a directory",
            path.display(),
            at.display()
        );
    }
    let probe = at.join(format!(".cofl-probe-{}", std::process::id()));
    match fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
    {
        Ok(_) => {
            fs::remove_file(&probe).ok();
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => bail!(
            "{flag} {}: cannot write in {} ({e})",
            path.display(),
            at.display()
        ),
    }
}

/// Output files of one command written together: each is staged under a temporary name beside
/// it by [`OutputFiles::add`] and all are renamed into place by [`OutputFiles::commit`]; dropped
/// without commit, the staged files are removed and no output is touched.
#[derive(Debug, Default)]
pub struct OutputFiles {
    staged: Vec<(PathBuf, PathBuf)>,
    committed: bool,
}

impl OutputFiles {
    /// No files yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Stage `bytes` for `path` (its parent directories are created).
    pub fn add(&mut self, path: &Path, bytes: &[u8]) -> Result<()> {
        let tmp = staging_path(path)?;
        let tmp = tmp.with_file_name(format!(
            "{}-{}",
            tmp.file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default(),
            self.staged.len()
        ));
        fs::write(&tmp, bytes).map_err(|e| {
            fs::remove_file(&tmp).ok();
            anyhow::anyhow!("{}: cannot write ({e})", path.display())
        })?;
        self.staged.push((tmp, path.to_path_buf()));
        Ok(())
    }

    /// Stage an RGB image as PNG for `path`.
    pub fn add_png(&mut self, path: &Path, img: &image::RgbImage) -> Result<()> {
        let mut buf = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
            .with_context(|| format!("{}: cannot encode PNG", path.display()))?;
        self.add(path, &buf)
    }

    /// Rename every staged file into place.
    pub fn commit(mut self) -> Result<()> {
        for (tmp, dst) in &self.staged {
            fs::rename(tmp, dst)
                .with_context(|| format!("{}: cannot move into place", dst.display()))?;
        }
        self.committed = true;
        Ok(())
    }
}

impl Drop for OutputFiles {
    fn drop(&mut self) {
        if !self.committed {
            for (tmp, _) in &self.staged {
                fs::remove_file(tmp).ok();
            }
        }
    }
}

/// Write `bytes` to `path` atomically (temporary file in the same directory, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = staging_path(path)?;
    fs::write(&tmp, bytes).with_context(|| format!("{}: cannot write", path.display()))?;
    fs::rename(&tmp, path).map_err(|e| {
        fs::remove_file(&tmp).ok();
        anyhow::anyhow!("{}: cannot move into place ({e})", path.display())
    })
}

/// Write an array as `.npy` atomically.
pub fn write_atomic_npy<A, S, D>(path: &Path, array: &ArrayBase<S, D>) -> Result<()>
where
    A: WritableElement,
    S: Data<Elem = A>,
    D: Dimension,
{
    let mut buf = Vec::new();
    ndarray_npy::WriteNpyExt::write_npy(array, &mut buf)
        .with_context(|| format!("{}: cannot encode .npy", path.display()))?;
    write_atomic(path, &buf)
}

/// Encode an RGB image as PNG and write it atomically.
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .with_context(|| format!("{}: cannot encode PNG", path.display()))?;
    write_atomic(path, &buf)
}

/// Parse `"X,Y"` into a point.
pub fn parse_point(text: &str) -> Result<[f64; 2]> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y] = parts.as_slice() else {
        bail!("point {text:?}: expected X,Y (two comma-separated numbers)");
    };
    let parse = |s: &str| {
        s.parse::<f64>()
            .map_err(|_| anyhow::anyhow!("point {text:?}: {s:?} is not a number"))
    };
    Ok([parse(x)?, parse(y)?])
}

/// Read a TOML configuration file into `T`, or `T::default()` without one. Errors name the file:
/// `FILE: cannot read (…)` or `FILE: <the TOML error>`.
pub fn read_toml_or_default<T: serde::de::DeserializeOwned + Default>(
    path: Option<&Path>,
) -> Result<T> {
    match path {
        Some(p) => {
            let text = fs::read_to_string(p)
                .map_err(|e| anyhow::anyhow!("{}: cannot read ({e})", p.display()))?;
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", p.display(), e.message()))
        }
        None => Ok(T::default()),
    }
}

/// `90s`, `30m`, `2h` or a plain number of seconds → seconds (positive, at most 1e7).
pub fn parse_duration(text: &str) -> std::result::Result<f64, String> {
    let t = text.trim();
    let (num, unit) = match t.char_indices().last() {
        Some((i, 's')) => (&t[..i], 1.0),
        Some((i, 'm')) => (&t[..i], 60.0),
        Some((i, 'h')) => (&t[..i], 3600.0),
        _ => (t, 1.0),
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("{text:?} is not a duration (e.g. 90s, 30m, 2h)"))?;
    let secs = v * unit;
    if !(secs.is_finite() && secs > 0.0 && secs <= 1e7) {
        return Err(format!(
            "{text:?}: expected a positive duration up to 1e7 s"
        ));
    }
    Ok(secs)
}
