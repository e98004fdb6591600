//! Writing files so that nothing already written is lost: the one place where
//! ortrack creates output files.
//!
//! - A regular file (or a new path) is written to a temporary sibling named
//!   `.NAME.ortrack-tmp.PID-N`, flushed and fsynced, then renamed over the
//!   target, so a reader never sees half a file and a failed run leaves the
//!   previous file intact. The temporary is removed on failure and on drop.
//! - A symbolic link is followed: its target is replaced, the link stays.
//! - Anything else that exists and is not a regular file (a FIFO, a device
//!   such as `/dev/null` or `/dev/full`) is written directly, never replaced.
//! - `-` is standard output.
//! - New files get the usual permissions (`0666` less the umask); a replaced
//!   file keeps its permissions.
//! - A temporary left by a killed process (its PID no longer running) is
//!   removed the next time ortrack writes the same output: only files named
//!   exactly `.NAME.ortrack-tmp.PID-N` for that output's `NAME`, nothing else.

use std::collections::HashSet;
use std::ffi::OsString;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// The marker in the name of every temporary file ortrack writes.
pub const TEMP_TAG: &str = ".ortrack-tmp.";

/// [`std::fs::create_dir_all`] with an error a user can act on: where `path`, or a
/// folder above it, exists as a file, the error (kind `NotADirectory`) names that file
/// ("... is a file, expected a folder") instead of the bare "File exists" / "Not a
/// directory" of the system call. The one place output folders are created.
pub fn create_dir_all(path: &Path) -> io::Result<()> {
    let Err(e) = std::fs::create_dir_all(path) else {
        return Ok(());
    };
    // The nearest part of the path that exists decides: a file there is the cause.
    let existing = path
        .ancestors()
        .filter(|a| !a.as_os_str().is_empty())
        .find_map(|a| std::fs::metadata(a).ok().map(|m| (a, m)));
    match existing {
        Some((a, m)) if !m.is_dir() => Err(io::Error::new(
            io::ErrorKind::NotADirectory,
            format!("{} is a file, expected a folder", a.display()),
        )),
        _ => Err(e),
    }
}

/// Error (kind `IsADirectory`) when `path` can only name a folder: it ends in
/// `/` (or `/.`, `..`), as `newdir/` does. A file written there would fail
/// only when renamed into place, after all the work, with a bare "Not a
/// directory".
pub fn check_file_path(path: &Path) -> io::Result<()> {
    let b = path.as_os_str().as_encoded_bytes();
    let end = if b.ends_with(b"/") {
        "'/'"
    } else if b.ends_with(b"/.") || b == b"." || path.file_name().is_none() {
        "'.' or '..'"
    } else {
        return Ok(());
    };
    Err(io::Error::new(
        io::ErrorKind::IsADirectory,
        format!(
            "{} names a folder (it ends in {end}); expected the path of a file",
            path.display()
        ),
    ))
}

/// Creates the folder a new file at `path` goes in (nothing for a bare file name), as
/// [`create_dir_all`]; a `path` that names a folder is refused first
/// ([`check_file_path`]).
pub fn create_parent_dir(path: &Path) -> io::Result<()> {
    check_file_path(path)?;
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => create_dir_all(p),
        _ => Ok(()),
    }
}

/// Writes `bytes` to `path` atomically (see the module documentation for
/// symlinks, devices and `-`). The parent folder must exist.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)?;
    f.commit()
}

/// An output file being written; it appears at its path only on
/// [`AtomicFile::commit`]. Dropped uncommitted, its temporary is removed.
#[derive(Debug)]
pub struct AtomicFile {
    kind: Kind,
}

#[derive(Debug)]
enum Kind {
    Stdout(io::Stdout),
    Direct(File),
    Temp {
        file: File,
        tmp: PathBuf,
        target: PathBuf,
        mode: Option<std::fs::Permissions>,
    },
    Done,
}

/// Follows symbolic links from `path` to the path that will really be written.
fn follow_links(path: &Path) -> io::Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let link = std::fs::read_link(&p)?;
                p = match p.parent() {
                    Some(dir) if link.is_relative() => dir.join(link),
                    _ => link,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(io::Error::other(format!(
        "{}: too many levels of symbolic links",
        path.display()
    )))
}

fn parent_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

impl AtomicFile {
    /// Starts writing `path`.
    pub fn create(path: &Path) -> io::Result<Self> {
        if path == Path::new("-") {
            return Ok(Self {
                kind: Kind::Stdout(io::stdout()),
            });
        }
        check_file_path(path)?;
        let target = follow_links(path)?;
        let existing = std::fs::metadata(&target).ok();
        if let Some(m) = &existing {
            if m.is_dir() {
                return Err(io::Error::new(
                    io::ErrorKind::IsADirectory,
                    format!("{} is a folder, expected a file", path.display()),
                ));
            }
            if !m.is_file() {
                let file = std::fs::OpenOptions::new().write(true).open(&target)?;
                return Ok(Self {
                    kind: Kind::Direct(file),
                });
            }
        }
        let dir = parent_of(&target);
        remove_stale_temps_once(&target);
        let tmp = dir.join(temp_name(&target));
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        Ok(Self {
            kind: Kind::Temp {
                file,
                tmp,
                target,
                mode: existing.map(|m| m.permissions()),
            },
        })
    }

    /// Finishes the file: flushed, fsynced and renamed into place.
    pub fn commit(mut self) -> io::Result<()> {
        match std::mem::replace(&mut self.kind, Kind::Done) {
            Kind::Stdout(mut s) => s.flush(),
            Kind::Direct(mut f) => f.flush(),
            Kind::Temp {
                mut file,
                tmp,
                target,
                mode,
            } => {
                let r = (|| {
                    file.flush()?;
                    if let Some(mode) = mode {
                        file.set_permissions(mode)?;
                    }
                    file.sync_all()?;
                    drop(file);
                    std::fs::rename(&tmp, &target)
                })();
                if r.is_err() {
                    let _ = std::fs::remove_file(&tmp);
                }
                r
            }
            Kind::Done => Ok(()),
        }
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match &mut self.kind {
            Kind::Stdout(s) => s.write(buf),
            Kind::Direct(f) | Kind::Temp { file: f, .. } => f.write(buf),
            Kind::Done => Err(io::Error::other("write after commit")),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match &mut self.kind {
            Kind::Stdout(s) => s.flush(),
            Kind::Direct(f) | Kind::Temp { file: f, .. } => f.flush(),
            Kind::Done => Ok(()),
        }
    }
}

/// Seeking is for writers that patch their output (the MP4 writer fills in its
/// header's sizes); standard output cannot seek.
impl std::io::Seek for AtomicFile {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        match &mut self.kind {
            Kind::Direct(f) | Kind::Temp { file: f, .. } => f.seek(pos),
            Kind::Stdout(_) => Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "standard output cannot seek",
            )),
            Kind::Done => Err(io::Error::other("seek after commit")),
        }
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Kind::Temp { tmp, .. } = &self.kind {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// `.NAME.ortrack-tmp.PID-N`, N counting the temporaries of this process.
fn temp_name(target: &Path) -> OsString {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    format!(".{name}{TEMP_TAG}{}-{n}", std::process::id()).into()
}

/// The PID in `name` if it is exactly one of our temporaries,
/// `.NAME.ortrack-tmp.PID-N` (`NAME` non-empty, `PID` and `N` decimal digits),
/// and, given `target`, one for that file name; `None` for any other name (a
/// user's `.notes.tmp4000000` included).
fn temp_pid(name: &str, target: Option<&str>) -> Option<u32> {
    let (stem, rest) = name.rsplit_once(TEMP_TAG)?;
    let target_name = stem.strip_prefix('.').filter(|t| !t.is_empty())?;
    if target.is_some_and(|t| t != target_name) {
        return None;
    }
    let (pid, n) = rest.split_once('-')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    (digits(pid) && digits(n))
        .then(|| pid.parse().ok())
        .flatten()
}

/// Whether process `pid` may still be running (and so still writing).
fn may_be_running(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    let proc = Path::new("/proc");
    if proc.is_dir() {
        proc.join(pid.to_string()).exists()
    } else {
        // No process table to ask: leave it to a human.
        true
    }
}

/// Removes the temporaries that killed ortrack processes left in `dir`
/// (files named exactly `.NAME.ortrack-tmp.PID-N`, `PID` not running);
/// returns how many. Files of running processes and all other files stay.
pub fn remove_stale_temps(dir: &Path) -> usize {
    remove_stale_temps_of(dir, None)
}

/// [`remove_stale_temps`] for the temporaries of one output file name only
/// (`target`), or of any name.
fn remove_stale_temps_of(dir: &Path, target: Option<&str>) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = temp_pid(&name, target) else {
            continue;
        };
        let is_file = e.file_type().is_ok_and(|t| t.is_file());
        if is_file && !may_be_running(pid) && std::fs::remove_file(e.path()).is_ok() {
            tracing::info!("removed {} (left by a killed run)", e.path().display());
            removed += 1;
        }
    }
    removed
}

/// Removes the stale temporaries of `target` (see [`remove_stale_temps`]),
/// at most once per output path and process.
fn remove_stale_temps_once(target: &Path) {
    static DONE: Mutex<Option<HashSet<PathBuf>>> = Mutex::new(None);
    let dir = parent_of(target);
    let Some(name) = target.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return;
    };
    let key = dir
        .canonicalize()
        .unwrap_or_else(|_| dir.to_path_buf())
        .join(&name);
    let first = DONE
        .lock()
        .map(|mut g| g.get_or_insert_with(HashSet::new).insert(key))
        .unwrap_or(false);
    if first {
        remove_stale_temps_of(dir, Some(&name));
    }
}

/// The file a path will write, for comparing outputs: links followed, the
/// folder made absolute.
fn identity(path: &Path) -> PathBuf {
    if path == Path::new("-") {
        return path.to_path_buf();
    }
    let t = follow_links(path).unwrap_or_else(|_| path.to_path_buf());
    let dir = parent_of(&t);
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    match t.file_name() {
        Some(n) => dir.join(n),
        None => dir,
    }
}

/// Error when two of the named outputs (`(option, path)`) are the same file
/// (after following links), which would make one overwrite the other.
pub fn check_distinct_outputs(outputs: &[(&str, &Path)]) -> io::Result<()> {
    let ids: Vec<PathBuf> = outputs.iter().map(|(_, p)| identity(p)).collect();
    for i in 0..ids.len() {
        for j in i + 1..ids.len() {
            if ids[i] == ids[j] {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!(
                        "{} and {} are the same file ({}): give each output its own path",
                        outputs[i].0,
                        outputs[j].0,
                        outputs[j].1.display()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Error when an output would be written over one of the inputs, which would
/// destroy it (or, for a folder of frames, mix the outputs into the input).
/// `outputs` and `inputs` are `(what, path)` pairs; an output is an input when
/// both name the same existing file or folder (same device and inode, links
/// followed), so a different spelling of the path is caught too. An output
/// that does not exist yet is no input; `-` (standard input or output) is
/// skipped.
pub fn check_outputs_spare_inputs(
    outputs: &[(&str, &Path)],
    inputs: &[(&str, &Path)],
) -> io::Result<()> {
    use std::collections::HashMap;
    use std::os::unix::fs::MetadataExt;
    let id = |p: &Path| {
        (p != Path::new("-"))
            .then(|| std::fs::metadata(p).ok())
            .flatten()
            .map(|m| (m.dev(), m.ino()))
    };
    let outs: Vec<_> = outputs
        .iter()
        .filter_map(|(what, p)| id(p).map(|i| (i, *what, *p)))
        .collect();
    if outs.is_empty() {
        return Ok(());
    }
    let ins: HashMap<_, _> = inputs
        .iter()
        .filter_map(|(what, p)| id(p).map(|i| (i, (*what, *p))))
        .collect();
    for (i, what, p) in outs {
        if let Some((in_what, in_path)) = ins.get(&i) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "{what} {} is the {in_what} {}: writing it would destroy the input; \
                     give the output another path",
                    p.display(),
                    in_path.display()
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn create_dir_all_names_the_file_in_the_way() {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("f");
        std::fs::write(&file, "x").unwrap();
        // The path itself, and a folder below a file.
        for p in [file.clone(), file.join("a/b")] {
            let e = create_dir_all(&p).unwrap_err();
            assert_eq!(e.kind(), io::ErrorKind::NotADirectory, "{e}");
            assert_eq!(
                e.to_string(),
                format!("{} is a file, expected a folder", file.display())
            );
        }
        // Folders that can be made are made, an existing one is fine.
        let nested = d.path().join("x/y/z");
        create_dir_all(&nested).unwrap();
        create_dir_all(&nested).unwrap();
        assert!(nested.is_dir());
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "x");
    }

    #[test]
    fn a_symlink_is_written_through_to_its_target() {
        let d = tempfile::tempdir().unwrap();
        let real = d.path().join("real.txt");
        std::fs::write(&real, "old").unwrap();
        let link = d.path().join("link.txt");
        std::os::unix::fs::symlink("real.txt", &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read_to_string(&real).unwrap(), "new");
        assert_eq!(
            ortrack_testing::dir_names(d.path()),
            ["link.txt", "real.txt"]
        );
    }

    #[test]
    fn a_device_is_written_directly_not_replaced() {
        write_atomic(Path::new("/dev/null"), b"x").unwrap();
        assert!(!std::fs::metadata("/dev/null").unwrap().is_file());
        if Path::new("/dev/full").exists() {
            let e = write_atomic(Path::new("/dev/full"), b"x").unwrap_err();
            assert_eq!(e.raw_os_error(), Some(28), "{e}"); // ENOSPC, not a rename
            assert!(!std::fs::metadata("/dev/full").unwrap().is_file());
        }
    }

    #[test]
    fn a_fifo_is_written_directly() {
        let d = tempfile::tempdir().unwrap();
        let fifo = d.path().join("pipe");
        let ok = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            return; // no mkfifo on this system: nothing to test
        }
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || std::fs::read(&fifo).unwrap())
        };
        write_atomic(&fifo, b"through the pipe").unwrap();
        assert_eq!(reader.join().unwrap(), b"through the pipe");
        assert!(!std::fs::metadata(&fifo).unwrap().is_file());
        assert_eq!(ortrack_testing::dir_names(d.path()), ["pipe"]);
    }

    #[test]
    fn new_files_follow_the_umask_and_replaced_files_keep_their_mode() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.txt");
        write_atomic(&p, b"1").unwrap();
        // The test harness runs with the usual 022 umask or stricter; never 0600
        // by construction (0600 is what a mkstemp-style temporary would give).
        let reference = d.path().join("ref.txt");
        std::fs::write(&reference, "").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&p), mode(&reference));
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o640)).unwrap();
        write_atomic(&p, b"2").unwrap();
        assert_eq!(mode(&p), 0o640);
    }

    #[test]
    fn dropped_uncommitted_leaves_nothing_and_stale_temps_are_removed() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.txt");
        let mut f = AtomicFile::create(&p).unwrap();
        f.write_all(b"partial").unwrap();
        let tmp = ortrack_testing::dir_names(d.path());
        assert_eq!(tmp.len(), 1);
        assert!(tmp[0].starts_with(".a.txt.ortrack-tmp."), "{tmp:?}");
        drop(f);
        assert!(ortrack_testing::dir_names(d.path()).is_empty());
        // A killed run's temporaries (PID not running: beyond pid_max), the old
        // naming too; other hidden files stay.
        for n in [
            ".b.txt.ortrack-tmp.4294967295-0",
            ".c.txt.ortrack-tmp.4294967295-3",
            ".keep",
        ] {
            std::fs::write(d.path().join(n), "x").unwrap();
        }
        let live = format!(".d.txt.ortrack-tmp.{}-9", std::process::id());
        std::fs::write(d.path().join(&live), "x").unwrap();
        assert_eq!(remove_stale_temps(d.path()), 2);
        assert_eq!(
            ortrack_testing::dir_names(d.path()),
            [live, ".keep".to_string()]
        );
    }

    #[test]
    fn only_our_temporaries_of_the_output_being_written_are_removed() {
        let d = tempfile::tempdir().unwrap();
        // A user's files that merely look like temporaries, a temporary of
        // another output, and one of the output about to be written.
        let keep = [
            ".notes.tmp4000000",
            ".boxes.txt.tmp4294967295",
            ".boxes.txt.ortrack-tmp.4294967295",
            ".boxes.txt.ortrack-tmp.4294967295-x",
            ".ortrack-tmp.4294967295-0",
            "boxes.txt.ortrack-tmp.4294967295-0",
            ".other.txt.ortrack-tmp.4294967295-0",
        ];
        for n in keep {
            std::fs::write(d.path().join(n), "precious").unwrap();
        }
        std::fs::write(d.path().join(".boxes.txt.ortrack-tmp.4294967295-7"), "x").unwrap();
        write_atomic(&d.path().join("boxes.txt"), b"1,2,3,4\n").unwrap();
        let mut want: Vec<String> = keep.iter().map(|s| s.to_string()).collect();
        want.push("boxes.txt".into());
        want.sort();
        assert_eq!(ortrack_testing::dir_names(d.path()), want);
        for n in keep {
            assert_eq!(
                std::fs::read_to_string(d.path().join(n)).unwrap(),
                "precious"
            );
        }
    }

    #[test]
    fn an_output_that_is_an_input_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let frames = d.path().join("frames");
        std::fs::create_dir(&frames).unwrap();
        let f1 = frames.join("000001.jpg");
        std::fs::write(&f1, "jpeg").unwrap();
        let link = d.path().join("l.jpg");
        std::os::unix::fs::symlink(&f1, &link).unwrap();
        let ins = [
            ("--frames folder", frames.as_path()),
            ("frame", f1.as_path()),
        ];
        let e = check_outputs_spare_inputs(&[("--output", &link)], &ins).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "--output {} is the frame {}: writing it would destroy the input; \
                 give the output another path",
                link.display(),
                f1.display()
            )
        );
        let dotted = frames.join(".");
        let e = check_outputs_spare_inputs(&[("--visualize", &dotted)], &ins).unwrap_err();
        assert!(e.to_string().contains("is the --frames folder"), "{e}");
        let fresh = frames.join("boxes.txt");
        let ok = [("--output", fresh.as_path()), ("--times", Path::new("-"))];
        check_outputs_spare_inputs(&ok, &ins).unwrap();

        // One file against one input.
        let a = d.path().join("a.bin");
        std::fs::write(&a, "x").unwrap();
        let check =
            |o: &Path| check_outputs_spare_inputs(&[("OUTPUT", o)], &[("INPUT", a.as_path())]);
        // The same path, spelt another way, a symlink to it, a hard link to it.
        let link = d.path().join("link.bin");
        std::os::unix::fs::symlink("a.bin", &link).unwrap();
        let hard = d.path().join("hard.bin");
        std::fs::hard_link(&a, &hard).unwrap();
        for o in [a.clone(), d.path().join("./a.bin"), link, hard] {
            let e = check(&o).unwrap_err();
            assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
            assert!(e.to_string().contains("is the INPUT"), "{e}");
        }
        // Another file, a file still to be made, a device.
        let b = d.path().join("b.bin");
        check(&b).unwrap();
        std::fs::write(&b, "x").unwrap();
        check(&b).unwrap();
        check(Path::new("/dev/null")).unwrap();
        check(Path::new("-")).unwrap();
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "x");
    }

    #[test]
    fn same_outputs_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("a.txt");
        let link = d.path().join("l.txt");
        std::os::unix::fs::symlink(&a, &link).unwrap();
        assert!(
            check_distinct_outputs(&[("--output", &a), ("--times", &d.path().join("b"))]).is_ok()
        );
        let e = check_distinct_outputs(&[("--output", &a), ("--times", &link)]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("--output and --times are the same file"),
            "{e}"
        );
        let dot = d.path().join(".").join("a.txt");
        assert!(check_distinct_outputs(&[("--output", &a), ("--scores", &dot)]).is_err());
        assert!(write_atomic(d.path(), b"x").is_err());
    }
}
