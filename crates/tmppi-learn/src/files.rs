//! Files written so that a crash never leaves half of one, and read back only when they
//! are what was written.
//!
//! [`write_atomic`] writes a temporary file of a name no other writer uses, syncs it,
//! renames it into place and syncs the folder; [`sha256_hex`] is the checksum the
//! manifests and model cards record for every file they list, and [`read_verified`]
//! reads a file back only if it still has it.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};

use crate::LearnError;

/// A unique temporary name for `path` in its folder: the process and a counter, so two
/// writers (threads or processes) never share one.
pub fn temporary_path(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(
        ".{}-{}.tmp",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically: a temporary file, synced, renamed into place,
/// then the folder synced so the rename itself survives a crash.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), LearnError> {
    let tmp = temporary_path(path);
    let mut file = std::fs::File::create(&tmp).map_err(|e| LearnError::io(&tmp, e))?;
    let written = file.write_all(bytes).and_then(|()| file.sync_all());
    drop(file);
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(LearnError::io(&tmp, e));
    }
    rename_durably(&tmp, path)
}

/// Renames `from` to `to` and syncs the folder of `to`.
pub fn rename_durably(from: &Path, to: &Path) -> Result<(), LearnError> {
    std::fs::rename(from, to).map_err(|e| LearnError::io(to, e))?;
    let folder = match to.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    // Opening a folder to sync it works on Unix; elsewhere the rename stands unsynced.
    if cfg!(unix) {
        std::fs::File::open(folder)
            .and_then(|d| d.sync_all())
            .map_err(|e| LearnError::io(folder, e))?;
    }
    Ok(())
}

/// Writes `value` as pretty JSON (and a final newline) to `path` atomically.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), LearnError> {
    let mut text = serde_json::to_string_pretty(value).map_err(|e| LearnError::Parse {
        source_name: path.display().to_string(),
        message: e.to_string(),
    })?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// The kind of an output folder: the command that made it. Each command writes only
/// into a new (or empty) folder or one of its own kind, so that, say, a run never
/// replaces a model's `config.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FolderKind {
    /// One episode of `tmppi run`.
    Run,
    /// A set of episodes of `tmppi run --seeds`.
    RunSet,
    /// A dataset of `tmppi collect`.
    Dataset,
    /// A model of `tmppi train`.
    Model,
    /// An evaluation of `tmppi eval`.
    Evaluation,
    /// A reproduction of `tmppi reproduce`.
    Reproduction,
    /// A planning step exported by `tmppi bench --export`.
    BenchExport,
}

impl FolderKind {
    /// What the kind is, in words, with its command.
    pub fn describe(self) -> &'static str {
        match self {
            FolderKind::Run => "a run folder (`tmppi run`)",
            FolderKind::RunSet => "a run-set folder (`tmppi run --seeds`)",
            FolderKind::Dataset => "a dataset folder (`tmppi collect`)",
            FolderKind::Model => "a model folder (`tmppi train`)",
            FolderKind::Evaluation => "an evaluation folder (`tmppi eval`)",
            FolderKind::Reproduction => "a reproduction folder (`tmppi reproduce`)",
            FolderKind::BenchExport => "a benchmark export folder (`tmppi bench --export`)",
        }
    }
}

/// The marker file naming an output folder's kind.
pub const FOLDER_MARKER: &str = ".made-by.json";

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Marker {
    kind: FolderKind,
}

/// Makes `dir` an output folder of `kind`: creates it and its marker if it is new or
/// empty, accepts it if its marker names `kind`, and otherwise refuses, naming what it
/// is, before anything is written into it.
pub fn claim_folder(dir: &Path, kind: FolderKind) -> Result<(), LearnError> {
    let marker = dir.join(FOLDER_MARKER);
    let refuse = |reason: String| LearnError::Folder {
        path: dir.to_path_buf(),
        reason,
    };
    if marker.exists() {
        let text = std::fs::read_to_string(&marker).map_err(|e| LearnError::io(&marker, e))?;
        let found: Marker = serde_json::from_str(&text).map_err(|e| LearnError::Parse {
            source_name: marker.display().to_string(),
            message: e.to_string(),
        })?;
        if found.kind != kind {
            return Err(refuse(format!(
                "is {}, not {}; choose another output folder",
                found.kind.describe(),
                kind.describe()
            )));
        }
        return Ok(());
    }
    if dir.exists() {
        let mut entries = std::fs::read_dir(dir).map_err(|e| LearnError::io(dir, e))?;
        if entries.next().is_some() {
            return Err(refuse(format!(
                "holds files but no `{FOLDER_MARKER}`, so it was not made by this version of \
                 tmppi as {}; choose another output folder (or an empty one)",
                kind.describe()
            )));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
    write_json(&marker, &Marker { kind })
}

/// The lock file of an output folder.
pub const LOCK: &str = ".lock";

/// One writer at a time for an output folder: `DIR/.lock` holds the writer's process
/// id while it works and is removed when the lock is dropped (also when a run
/// unwinds). A lock left by a process that is gone (a killed run) is taken over; where
/// that cannot be told (no `/proc`), the message says how to remove it.
#[derive(Debug)]
pub struct FolderLock {
    path: PathBuf,
}

impl FolderLock {
    /// Locks `dir` (which must exist) for this process.
    pub fn acquire(dir: &Path) -> Result<Self, LearnError> {
        let path = dir.join(LOCK);
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut file) => {
                    write!(file, "{}", std::process::id()).map_err(|e| LearnError::io(&path, e))?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default();
                    let holder = holder.trim().to_string();
                    let can_tell = Path::new("/proc/self").exists();
                    let gone = can_tell
                        && holder.parse::<u32>().is_ok()
                        && !Path::new(&format!("/proc/{holder}")).exists();
                    if !gone {
                        return Err(LearnError::Folder {
                            path: dir.to_path_buf(),
                            reason: format!(
                                "another tmppi process (pid {holder}) is writing this folder; \
                                 wait for it to finish, or remove `{}` if it is gone",
                                path.display()
                            ),
                        });
                    }
                    // The holder was killed: its lock is stale. Take it over by moving it
                    // to a name of our own (a rename succeeds for one process only), and
                    // check that what moved is still the dead holder's lock: if another
                    // process renewed it meanwhile, put it back and report it busy.
                    let moved = temporary_path(&path);
                    if std::fs::rename(&path, &moved).is_ok() {
                        let content = std::fs::read_to_string(&moved).unwrap_or_default();
                        if content.trim() != holder {
                            let _ = std::fs::rename(&moved, &path);
                            continue;
                        }
                        let _ = std::fs::remove_file(&moved);
                    }
                }
                Err(e) => return Err(LearnError::io(&path, e)),
            }
        }
        Err(LearnError::Folder {
            path: dir.to_path_buf(),
            reason: format!("could not take `{}`", path.display()),
        })
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The SHA-256 of `bytes`, as 64 lowercase hex digits.
pub fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
}

/// The SHA-256 of the file at `path`.
pub fn sha256_of_file(path: &Path) -> Result<String, LearnError> {
    let bytes = std::fs::read(path).map_err(|e| LearnError::io(path, e))?;
    Ok(sha256_hex(&bytes))
}

/// Reads `path` whole and checks it against the SHA-256 `expected` recorded when it
/// was written; a mismatch is an error naming the file.
pub fn read_verified(path: &Path, expected: &str) -> Result<Vec<u8>, LearnError> {
    let bytes = std::fs::read(path).map_err(|e| LearnError::io(path, e))?;
    let found = sha256_hex(&bytes);
    if found != expected {
        return Err(LearnError::Corrupt {
            path: path.to_path_buf(),
            reason: format!(
                "its SHA-256 is {found}, but {expected} was recorded when it was written: the \
                 file has changed or is damaged"
            ),
        });
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_whole_files_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("tmppi-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["a.json"]);
        let err = write_atomic(&dir.join("missing/b.json"), b"x").unwrap_err();
        assert!(err.to_string().contains("missing/b.json"), "{err}");
        // Two temporary names for one path never coincide.
        assert_ne!(temporary_path(&path), temporary_path(&path));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn folders_are_written_only_by_their_own_kind() {
        let root = std::env::temp_dir().join(format!("tmppi-claim-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let model = root.join("model");
        claim_folder(&model, FolderKind::Model).unwrap();
        claim_folder(&model, FolderKind::Model).unwrap();
        let err = claim_folder(&model, FolderKind::Run)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("is a model folder (`tmppi train`), not a run folder"),
            "{err}"
        );
        // An existing folder with files but no marker is refused; an empty one is taken.
        let other = root.join("other");
        std::fs::create_dir_all(&other).unwrap();
        claim_folder(&other, FolderKind::Dataset).unwrap();
        let stray = root.join("stray");
        std::fs::create_dir_all(&stray).unwrap();
        std::fs::write(stray.join("notes.txt"), "mine").unwrap();
        let err = claim_folder(&stray, FolderKind::Run)
            .unwrap_err()
            .to_string();
        assert!(err.contains("no `.made-by.json`"), "{err}");
        assert_eq!(
            std::fs::read_to_string(stray.join("notes.txt")).unwrap(),
            "mine"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn one_writer_at_a_time_and_stale_locks_are_taken_over() {
        let dir = std::env::temp_dir().join(format!("tmppi-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let lock = FolderLock::acquire(&dir).unwrap();
        let err = FolderLock::acquire(&dir).unwrap_err().to_string();
        assert!(
            err.contains("another tmppi process") && err.contains(".lock"),
            "{err}"
        );
        drop(lock);
        assert!(!dir.join(LOCK).exists());
        if Path::new("/proc/self").exists() {
            // A lock of a process that no longer runs (pid 2³¹ − 2 never does).
            std::fs::write(dir.join(LOCK), "2147483646").unwrap();
            let again = FolderLock::acquire(&dir).unwrap();
            drop(again);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn checksums_catch_a_flipped_byte() {
        // The SHA-256 of "abc" (FIPS 180-2, appendix B.1).
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let dir = std::env::temp_dir().join(format!("tmppi-sha-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("shard.bin");
        write_atomic(&path, b"some bytes").unwrap();
        let sum = sha256_of_file(&path).unwrap();
        assert_eq!(read_verified(&path, &sum).unwrap(), b"some bytes");
        std::fs::write(&path, b"some bytez").unwrap();
        let err = read_verified(&path, &sum).unwrap_err().to_string();
        assert!(
            err.contains("shard.bin") && err.contains("SHA-256"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
