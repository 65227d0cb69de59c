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

/// A unique temporary name for `path` in its folder, `NAME.PID-N.tmp`: the process and
/// a counter, so two writers (threads or processes) never share one.
pub fn temporary_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}.tmp", temporary_tag()));
    path.with_file_name(name)
}

/// A unique temporary name for a picture `STEM.EXT` that keeps its extension (which
/// tells the drawing backend the format): `STEM.PID-N.tmp.EXT`.
pub fn temporary_picture_path(stem: &Path, extension: &str) -> PathBuf {
    let mut name = stem.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}.tmp.{extension}", temporary_tag()));
    stem.with_file_name(name)
}

fn temporary_tag() -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    format!(
        "{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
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

/// An output folder claimed for one command: the kernel's lock on `DIR/.lock` is held
/// while it lives. Dropped without anything written besides the marker (a command that
/// failed after the claim), the folder is left as it was found: the marker it wrote is
/// removed, and the folder too if the claim made it.
#[derive(Debug)]
pub struct FolderClaim {
    dir: PathBuf,
    made_folder: bool,
    wrote_marker: bool,
    _lock: FolderLock,
}

impl Drop for FolderClaim {
    fn drop(&mut self) {
        if !self.wrote_marker {
            return;
        }
        let Ok(entries) = std::fs::read_dir(&self.dir) else {
            return;
        };
        let untouched = entries.flatten().all(|e| {
            let name = e.file_name();
            name == FOLDER_MARKER || name == LOCK
        });
        if untouched {
            let _ = std::fs::remove_file(self.dir.join(FOLDER_MARKER));
            if self.made_folder {
                let _ = std::fs::remove_file(self.dir.join(LOCK));
                let _ = std::fs::remove_dir(&self.dir);
            }
        }
    }
}

/// Makes `dir` an output folder of `kind` and locks it: creates it if it is new, takes
/// its lock, then (under the lock, so two commands started together never see each
/// other's half-made folder) writes its marker if it is empty, accepts it if its marker
/// names `kind`, and otherwise refuses, naming what it is, before anything is written.
/// Temporary files that killed writers left behind are removed. An episode folder of a
/// run set is the set's, not a place for `tmppi run`.
pub fn claim_folder(dir: &Path, kind: FolderKind) -> Result<FolderClaim, LearnError> {
    if kind == FolderKind::Run {
        refuse_inside_run_set(dir)?;
    }
    refuse_inside_reproduction(dir, kind)?;
    claim_folder_unchecked(dir, kind)
}

/// Refuses a reproduction's task folder (`R/nav2d`) as any command's output folder, and
/// any folder inside a reproduction as another reproduction's: they are that
/// reproduction's, which makes its stages' folders there itself.
fn refuse_inside_reproduction(dir: &Path, kind: FolderKind) -> Result<(), LearnError> {
    let Ok(absolute) = std::path::absolute(dir) else {
        return Ok(());
    };
    let mut ancestors = absolute.ancestors().skip(1);
    let is_reproduction = |p: &Path| {
        read_marker(p)
            .ok()
            .flatten()
            .is_some_and(|k| k == FolderKind::Reproduction)
    };
    let task_folder = ancestors.next().is_some_and(is_reproduction);
    let found = if task_folder {
        absolute.parent()
    } else if kind == FolderKind::Reproduction {
        ancestors.find(|p| is_reproduction(p))
    } else {
        None
    };
    let Some(reproduction) = found else {
        return Ok(());
    };
    let resume = if kind == FolderKind::Reproduction {
        format!(
            "to resume that reproduction give its folder, {}; else ",
            reproduction.display()
        )
    } else {
        String::new()
    };
    Err(LearnError::Folder {
        path: dir.to_path_buf(),
        reason: format!(
            "is inside {}, {}, whose task folders hold its stages, which only it writes: \
             {resume}choose an output folder outside it",
            reproduction.display(),
            FolderKind::Reproduction.describe(),
        ),
    })
}

/// [`claim_folder`] for the episode folders a run set makes inside itself.
pub fn claim_episode_folder(dir: &Path) -> Result<FolderClaim, LearnError> {
    claim_folder_unchecked(dir, FolderKind::Run)
}

fn refuse_inside_run_set(dir: &Path) -> Result<(), LearnError> {
    let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) else {
        return Ok(());
    };
    if read_marker(parent)? == Some(FolderKind::RunSet) {
        return Err(LearnError::Folder {
            path: dir.to_path_buf(),
            reason: format!(
                "is inside {}, {}, whose episode folders only that command writes; choose an \
                 output folder outside it",
                parent.display(),
                FolderKind::RunSet.describe()
            ),
        });
    }
    Ok(())
}

/// The kind a folder's marker names, if it has one.
fn read_marker(dir: &Path) -> Result<Option<FolderKind>, LearnError> {
    let marker = dir.join(FOLDER_MARKER);
    if !marker.exists() {
        return Ok(None);
    }
    let text = read_capped(&marker, 4096)?;
    let found: Marker = serde_json::from_slice(&text).map_err(|e| LearnError::Parse {
        source_name: marker.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(Some(found.kind))
}

fn claim_folder_unchecked(dir: &Path, kind: FolderKind) -> Result<FolderClaim, LearnError> {
    let refuse = |reason: String| LearnError::Folder {
        path: dir.to_path_buf(),
        reason,
    };
    if dir.exists() && !dir.is_dir() {
        return Err(refuse(
            "is a file, not a folder; choose another output folder".into(),
        ));
    }
    let made_folder = !dir.exists();
    std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
    let lock = FolderLock::acquire(dir)?;
    let mut claim = FolderClaim {
        dir: dir.to_path_buf(),
        made_folder,
        wrote_marker: false,
        _lock: lock,
    };
    remove_stray_temporaries(dir)?;
    match read_marker(dir)? {
        Some(found) if found == kind => {
            // A marker is only a file: what the folder holds must agree with it.
            refuse_other_kinds_files(dir, kind)?;
            return Ok(claim);
        }
        Some(found) => {
            return Err(refuse(format!(
                "is {}, not {}; choose another output folder",
                found.describe(),
                kind.describe()
            )));
        }
        None => {}
    }
    let entries = std::fs::read_dir(dir).map_err(|e| LearnError::io(dir, e))?;
    if entries.flatten().any(|e| e.file_name() != LOCK) {
        return Err(refuse(format!(
            "holds files but no `{FOLDER_MARKER}`, so it was not made by this version of \
             tmppi as {}; choose another output folder (or an empty one)",
            kind.describe()
        )));
    }
    claim.wrote_marker = true;
    write_json(&dir.join(FOLDER_MARKER), &Marker { kind })?;
    Ok(claim)
}

/// The kind of output folder that alone writes an entry named `name` (a folder if
/// `is_dir`): its signature files, which no other command's folder holds. Names that
/// two kinds share (`config.json`, `summary.json`, `normaliser.json`, `report.md`,
/// `fingerprint.json`, …) are nobody's signature.
fn signature_of(name: &str, is_dir: bool) -> Option<FolderKind> {
    let numbered = |prefix: &str, suffix: &str| {
        name.strip_prefix(prefix)
            .and_then(|rest| rest.strip_suffix(suffix))
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
    };
    if is_dir {
        return numbered("seed-", "").then_some(FolderKind::RunSet);
    }
    Some(match name {
        "manifest.json" => FolderKind::Dataset,
        _ if numbered("shard-", ".safetensors") => FolderKind::Dataset,
        "model.safetensors" | "train_state.json" | "history.csv" => FolderKind::Model,
        _ if numbered("checkpoint-", ".safetensors") => FolderKind::Model,
        "finished.json" | "settings.json" | "episodes.csv" => FolderKind::Evaluation,
        "stage_times.json" => FolderKind::Reproduction,
        "trajectory.csv" | "obstacles.csv" => FolderKind::Run,
        "summary.csv" => FolderKind::RunSet,
        _ if name.ends_with(".f32") => FolderKind::BenchExport,
        _ => return None,
    })
}

/// Refuses `dir`, marked as of `kind`, if it holds a signature file of another kind
/// ([`signature_of`]): a marker copied or forged into another command's folder never
/// lets this command write over that command's files.
fn refuse_other_kinds_files(dir: &Path, kind: FolderKind) -> Result<(), LearnError> {
    let entries = std::fs::read_dir(dir).map_err(|e| LearnError::io(dir, e))?;
    let mut foreign: Vec<(String, FolderKind)> = entries
        .flatten()
        .filter_map(|entry| {
            let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
            let name = entry.file_name().into_string().ok()?;
            let owner = signature_of(&name, is_dir).filter(|&owner| owner != kind)?;
            Some((name, owner))
        })
        .collect();
    // The first by name, so that the message is the same every time.
    foreign.sort_by(|a, b| a.0.cmp(&b.0));
    match foreign.first() {
        Some((name, owner)) => Err(LearnError::Folder {
            path: dir.to_path_buf(),
            reason: format!(
                "holds `{name}`, which only {} holds, so it is not {} whatever its \
                 `{FOLDER_MARKER}` says; choose another output folder",
                owner.describe(),
                kind.describe()
            ),
        }),
        None => Ok(()),
    }
}

/// Whether `name` is a temporary file of [`temporary_path`] (or of a picture's
/// temporary name): `NAME.PID-N.tmp`, `NAME.PID-N.tmp.png`, `NAME.PID-N.tmp.svg`.
fn is_temporary(name: &str) -> bool {
    let stem = ["", ".png", ".svg"]
        .iter()
        .find_map(|ext| name.strip_suffix(&format!(".tmp{ext}")));
    let Some(stem) = stem else {
        return false;
    };
    let Some((_, tag)) = stem.rsplit_once('.') else {
        return false;
    };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    tag.split_once('-')
        .is_some_and(|(pid, n)| digits(pid) && digits(n))
}

/// Removes the temporary files in `dir` that writers killed mid-write left behind
/// (only the folder's lock holder writes there, so none is in use).
fn remove_stray_temporaries(dir: &Path) -> Result<(), LearnError> {
    let entries = std::fs::read_dir(dir).map_err(|e| LearnError::io(dir, e))?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        if name.to_str().is_some_and(is_temporary) && entry.path().is_file() {
            std::fs::remove_file(entry.path()).map_err(|e| LearnError::io(&entry.path(), e))?;
        }
    }
    Ok(())
}

/// The lock file of an output folder.
pub const LOCK: &str = ".lock";

/// One writer at a time for an output folder: an advisory lock the kernel holds on the
/// open file `DIR/.lock`, released when the lock is dropped or the process ends in any
/// way (killed, or a zombie nobody reaped). The process id written into the file is only
/// for the message; whatever the file holds never blocks the folder by itself.
#[derive(Debug)]
pub struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    /// Locks `dir` (which must exist) for this process.
    pub fn acquire(dir: &Path) -> Result<Self, LearnError> {
        let path = dir.join(LOCK);
        if path.is_dir() {
            // A folder in the lock file's place: an empty one is taken away.
            std::fs::remove_dir(&path).map_err(|e| LearnError::Folder {
                path: dir.to_path_buf(),
                reason: format!(
                    "`{}` is a folder, not a lock file, and cannot be removed ({e}); remove it",
                    path.display()
                ),
            })?;
        }
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| LearnError::io(&path, e))?;
        // A writer killed a moment ago may still be tearing down (its lock goes with its
        // last thread): give it a little while before calling the folder busy.
        let patience = std::time::Instant::now() + std::time::Duration::from_millis(1500);
        let mut locked = file.try_lock();
        while matches!(locked, Err(std::fs::TryLockError::WouldBlock))
            && std::time::Instant::now() < patience
        {
            std::thread::sleep(std::time::Duration::from_millis(25));
            locked = file.try_lock();
        }
        match locked {
            Ok(()) => {
                let pid = std::process::id().to_string();
                file.set_len(0)
                    .and_then(|()| file.write_all(pid.as_bytes()))
                    .map_err(|e| LearnError::io(&path, e))?;
                Ok(Self { _file: file })
            }
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = std::io::Read::read_to_string(
                    &mut std::io::Read::take(&mut file, 32),
                    &mut holder,
                );
                let holder = holder.trim();
                let who = if !holder.is_empty() && holder.bytes().all(|b| b.is_ascii_digit()) {
                    format!("another tmppi process (pid {holder})")
                } else {
                    "another tmppi process".to_string()
                };
                Err(LearnError::Folder {
                    path: dir.to_path_buf(),
                    reason: format!("{who} is writing this folder; wait for it to finish"),
                })
            }
            Err(std::fs::TryLockError::Error(e)) => Err(LearnError::io(&path, e)),
        }
    }
}

/// The most bytes tmppi reads of one file, by kind: more than such a file can hold, so
/// that no file (a huge one, or one that never ends) makes a command use more memory. A
/// dataset's shard is capped by what its manifest entry holds ([`crate::dataset`]).
pub mod cap {
    /// JSON records: manifests, model cards (`config.json`), `finished.json`, training
    /// state, folder markers, reproduction records.
    pub const RECORD: u64 = 16 << 20;
    /// A model's weights, or a training checkpoint.
    pub const WEIGHTS: u64 = 1 << 30;
    /// A dataset's or model's normalisers.
    pub const NORMALISERS: u64 = 64 << 20;
    /// A table (CSV) read back: a training history.
    pub const TABLE: u64 = 256 << 20;
}

/// Opens `path` for reading if it is a regular file (a symbolic link is followed):
/// a device (`/dev/zero`), FIFO, socket or folder is refused by name before it is
/// opened (opening a FIFO would wait for a writer), and again once open (in case it
/// was replaced meanwhile). Returns the file and its length.
pub fn open_regular(path: &Path) -> Result<(std::fs::File, u64), LearnError> {
    let not_regular = |kind: &str| LearnError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("is {kind}, not a regular file: tmppi reads only regular files"),
    };
    let meta = std::fs::metadata(path).map_err(|e| LearnError::io(path, e))?;
    if !meta.is_file() {
        return Err(not_regular(describe_file_type(&meta.file_type())));
    }
    let file = std::fs::File::open(path).map_err(|e| LearnError::io(path, e))?;
    let meta = file.metadata().map_err(|e| LearnError::io(path, e))?;
    if !meta.is_file() {
        return Err(not_regular(describe_file_type(&meta.file_type())));
    }
    Ok((file, meta.len()))
}

/// What a file that is not a regular one is, for the error.
fn describe_file_type(kind: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if kind.is_char_device() {
            return "a character device";
        }
        if kind.is_block_device() {
            return "a block device";
        }
        if kind.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if kind.is_socket() {
            return "a socket";
        }
    }
    if kind.is_dir() {
        "a folder"
    } else {
        "not a plain file"
    }
}

/// Reads `path` whole if it is a regular file ([`open_regular`]) of at most `cap`
/// bytes; a larger one is an error naming it, refused before it is read (and read no
/// further than the cap, should it grow meanwhile).
pub fn read_capped(path: &Path, cap: u64) -> Result<Vec<u8>, LearnError> {
    use std::io::Read;
    let too_large = || LearnError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("is larger than {cap} bytes, more than such a file can hold"),
    };
    let (file, len) = open_regular(path)?;
    if len > cap {
        return Err(too_large());
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| LearnError::io(path, e))?;
    if bytes.len() as u64 > cap {
        return Err(too_large());
    }
    Ok(bytes)
}

/// Reads `path` as UTF-8 text of at most `cap` bytes ([`read_capped`]).
pub fn read_text_capped(path: &Path, cap: u64) -> Result<String, LearnError> {
    String::from_utf8(read_capped(path, cap)?).map_err(|_| LearnError::Corrupt {
        path: path.to_path_buf(),
        reason: "is not UTF-8 text".into(),
    })
}

/// The record a finished output folder ends with: what was asked for, and the SHA-256
/// of every file the command wrote. Written last, so a folder without it is unfinished;
/// read back, every file it lists must still have its checksum.
pub const FINISHED: &str = "finished.json";

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Finished {
    request: serde_json::Value,
    files: std::collections::BTreeMap<String, String>,
}

/// Where an output folder stands against a request.
#[derive(Debug, PartialEq)]
pub enum FolderState {
    /// No [`FINISHED`] record: new, or a killed run's (written again from the start).
    Unfinished,
    /// Finished for this request, every file verified.
    Done,
}

/// Reads `dir`'s [`FINISHED`] record: [`FolderState::Done`] if it was made for
/// `request` and every file it lists is intact; an error naming the file that changed,
/// or the first setting that differs (a finished folder is never rewritten).
pub fn finished_state(dir: &Path, request: &serde_json::Value) -> Result<FolderState, LearnError> {
    if !dir.join(FINISHED).exists() {
        return Ok(FolderState::Unfinished);
    }
    let record = verify_finished_files(dir)?;
    if let Some((field, on_disk, requested)) = crate::first_difference(&record, request) {
        return Err(LearnError::Folder {
            path: dir.to_path_buf(),
            reason: format!(
                "holds a finished result made with `{field}` = {on_disk}, but {requested} was \
                 asked for; a finished folder is never rewritten: choose another output folder \
                 (or remove this one)"
            ),
        });
    }
    Ok(FolderState::Done)
}

/// Reads `dir`'s [`FINISHED`] record and checks every file it lists against its
/// checksum; returns the request it records.
pub fn verify_finished_files(dir: &Path) -> Result<serde_json::Value, LearnError> {
    let path = dir.join(FINISHED);
    let text = read_capped(&path, cap::RECORD)?;
    let record: Finished = serde_json::from_slice(&text).map_err(|e| LearnError::Parse {
        source_name: path.display().to_string(),
        message: e.to_string(),
    })?;
    for (name, sha256) in &record.files {
        if name.contains('/') || name.contains('\\') || name.starts_with('.') {
            return Err(LearnError::Corrupt {
                path,
                reason: format!("lists `{name}`, which is not a file of this folder"),
            });
        }
        verify_file(&dir.join(name), sha256)?;
    }
    Ok(record.request)
}

/// Marks `dir` unfinished (removes its [`FINISHED`] record) before it is written again.
pub fn mark_unfinished(dir: &Path) -> Result<(), LearnError> {
    let path = dir.join(FINISHED);
    match std::fs::remove_file(&path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(LearnError::io(&path, e)),
        _ => Ok(()),
    }
}

/// Writes `dir`'s [`FINISHED`] record for `request`, with the checksum of each of
/// `files` (names inside `dir`) as they are now.
pub fn mark_finished(
    dir: &Path,
    request: &serde_json::Value,
    files: &[String],
) -> Result<(), LearnError> {
    let files = files
        .iter()
        .map(|name| Ok((name.clone(), sha256_of_file(&dir.join(name))?)))
        .collect::<Result<_, LearnError>>()?;
    write_json(
        &dir.join(FINISHED),
        &Finished {
            request: request.clone(),
            files,
        },
    )
}

pub use tmppi_envs::program::sha256_hex;

/// The SHA-256 of the regular file at `path` ([`open_regular`]), read in pieces: any
/// size in constant memory.
pub fn sha256_of_file(path: &Path) -> Result<String, LearnError> {
    use std::io::Read;
    let (mut file, _) = open_regular(path)?;
    let mut hasher = Sha256::new();
    let mut buffer = vec![0u8; 1 << 16];
    loop {
        let n = file
            .read(&mut buffer)
            .map_err(|e| LearnError::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buffer[..n]);
    }
    Ok(format!("{:x}", hasher.finalize()))
}

/// Checks the file at `path` against the SHA-256 `expected` recorded when it was
/// written, in constant memory ([`sha256_of_file`]); a mismatch is an error naming it.
pub fn verify_file(path: &Path, expected: &str) -> Result<(), LearnError> {
    check_sha256(path, &sha256_of_file(path)?, expected)
}

/// Reads `path` whole, at most `cap` bytes ([`read_capped`]), and checks it against the
/// SHA-256 `expected` recorded when it was written; a mismatch is an error naming the
/// file.
pub fn read_verified(path: &Path, expected: &str, cap: u64) -> Result<Vec<u8>, LearnError> {
    let bytes = read_capped(path, cap)?;
    check_sha256(path, &sha256_hex(&bytes), expected)?;
    Ok(bytes)
}

/// An error naming `path` unless its checksum `found` is the one `expected`.
fn check_sha256(path: &Path, found: &str, expected: &str) -> Result<(), LearnError> {
    if found != expected {
        return Err(LearnError::Corrupt {
            path: path.to_path_buf(),
            reason: format!(
                "its SHA-256 is {found}, but {expected} was recorded when it was written: the \
                 file has changed or is damaged"
            ),
        });
    }
    Ok(())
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
        let claim = claim_folder(&model, FolderKind::Model).unwrap();
        std::fs::write(model.join("config.json"), "{}").unwrap();
        drop(claim);
        drop(claim_folder(&model, FolderKind::Model).unwrap());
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
        let claim = claim_folder(&other, FolderKind::Dataset).unwrap();
        std::fs::write(other.join("manifest.json"), "{}").unwrap();
        drop(claim);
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
    fn a_failed_command_leaves_the_folder_as_it_found_it() {
        let root = std::env::temp_dir().join(format!("tmppi-unclaim-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        // A new folder claimed and nothing written: gone again.
        let new = root.join("new");
        drop(claim_folder(&new, FolderKind::Evaluation).unwrap());
        assert!(!new.exists());
        // An empty folder that existed: still there, still empty of our marker.
        let empty = root.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        drop(claim_folder(&empty, FolderKind::Evaluation).unwrap());
        assert!(empty.exists() && !empty.join(FOLDER_MARKER).exists());
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_run_set_keeps_its_episode_folders() {
        let root = std::env::temp_dir().join(format!("tmppi-set-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let set = root.join("set");
        let claim = claim_folder(&set, FolderKind::RunSet).unwrap();
        let episode = claim_episode_folder(&set.join("seed-0")).unwrap();
        std::fs::write(set.join("seed-0/summary.json"), "{}").unwrap();
        drop(episode);
        drop(claim);
        let err = claim_folder(&set.join("seed-0"), FolderKind::Run)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("inside") && err.contains("run-set folder"),
            "{err}"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    /// Issue 38, "a forged `.made-by.json`": a model folder with a marker of kind
    /// `run` let `tmppi run` overwrite its `config.json`.
    #[test]
    fn a_forged_marker_never_opens_another_kinds_folder() {
        let root = std::env::temp_dir().join(format!("tmppi-forged-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for (kind, signature, other) in [
            (FolderKind::Model, "model.safetensors", FolderKind::Run),
            (
                FolderKind::Model,
                "checkpoint-00003.safetensors",
                FolderKind::Run,
            ),
            (FolderKind::Dataset, "manifest.json", FolderKind::Model),
            (
                FolderKind::Dataset,
                "shard-00000.safetensors",
                FolderKind::Run,
            ),
            (FolderKind::Evaluation, "finished.json", FolderKind::RunSet),
            (FolderKind::Run, "trajectory.csv", FolderKind::Evaluation),
            (FolderKind::RunSet, "summary.csv", FolderKind::Run),
            (
                FolderKind::Reproduction,
                "stage_times.json",
                FolderKind::Dataset,
            ),
            (
                FolderKind::BenchExport,
                "nav2d-samples.f32",
                FolderKind::Run,
            ),
        ] {
            let dir = root.join(signature);
            let claim = claim_folder(&dir, kind).unwrap();
            std::fs::write(dir.join(signature), "theirs").unwrap();
            std::fs::write(dir.join("config.json"), "theirs").unwrap();
            drop(claim);
            // Its own command still claims it.
            drop(claim_folder(&dir, kind).unwrap());
            // The marker forged to name another kind.
            write_json(&dir.join(FOLDER_MARKER), &Marker { kind: other }).unwrap();
            let err = claim_folder(&dir, other).unwrap_err().to_string();
            assert!(
                err.contains(&format!(
                    "holds `{signature}`, which only {}",
                    kind.describe()
                )) && err.contains("whatever its `.made-by.json` says"),
                "{signature}: {err}"
            );
            assert_eq!(std::fs::read(dir.join("config.json")).unwrap(), b"theirs");
        }
        // A run set's episode folders are its signature: a forged `run` marker on a set
        // is refused too.
        let set = root.join("set");
        let claim = claim_folder(&set, FolderKind::RunSet).unwrap();
        std::fs::create_dir_all(set.join("seed-4")).unwrap();
        drop(claim);
        write_json(
            &set.join(FOLDER_MARKER),
            &Marker {
                kind: FolderKind::Run,
            },
        )
        .unwrap();
        let err = claim_folder(&set, FolderKind::Run).unwrap_err().to_string();
        assert!(err.contains("holds `seed-4`"), "{err}");
        // Shared names (config.json, summary.json, report.md) are nobody's signature.
        for name in [
            "config.json",
            "summary.json",
            "report.md",
            "normaliser.json",
        ] {
            assert_eq!(signature_of(name, false), None, "{name}");
        }
        std::fs::remove_dir_all(&root).unwrap();
    }

    /// Issue 38, "`reproduce --out` a task subfolder is refused for the wrong reason":
    /// it was called a folder "not made by this version of tmppi".
    #[test]
    fn a_reproductions_task_folder_is_refused_as_part_of_it() {
        let root = std::env::temp_dir().join(format!("tmppi-repro-sub-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let reproduction = root.join("repro");
        let claim = claim_folder(&reproduction, FolderKind::Reproduction).unwrap();
        let stage = claim_folder(&reproduction.join("nav2d/data"), FolderKind::Dataset).unwrap();
        std::fs::write(reproduction.join("nav2d/data/manifest.json"), "{}").unwrap();
        drop(stage);
        drop(claim);
        for (dir, kind) in [
            ("nav2d", FolderKind::Reproduction),
            ("racing", FolderKind::Reproduction),
            ("nav2d/other", FolderKind::Reproduction),
            ("nav2d", FolderKind::Run),
            ("nav2d", FolderKind::Dataset),
        ] {
            let err = claim_folder(&reproduction.join(dir), kind)
                .unwrap_err()
                .to_string();
            assert!(
                err.contains(&format!("is inside {}", reproduction.display()))
                    && err.contains("a reproduction folder (`tmppi reproduce`)")
                    && !err.contains("not made by this version"),
                "{dir}: {err}"
            );
            assert_eq!(
                err.contains("to resume that reproduction give its folder"),
                kind == FolderKind::Reproduction,
                "{err}"
            );
        }
        assert!(!reproduction.join("racing").exists());
        // Its stage folders stay their commands', and the reproduction its own.
        drop(claim_folder(&reproduction.join("nav2d/data"), FolderKind::Dataset).unwrap());
        drop(claim_folder(&reproduction, FolderKind::Reproduction).unwrap());
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn one_writer_at_a_time_and_what_a_lock_file_holds_never_blocks() {
        let dir = std::env::temp_dir().join(format!("tmppi-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let lock = FolderLock::acquire(&dir).unwrap();
        let err = FolderLock::acquire(&dir).unwrap_err().to_string();
        assert!(
            err.contains(&format!(
                "another tmppi process (pid {})",
                std::process::id()
            )),
            "{err}"
        );
        drop(lock);
        // Released with the file: the file itself may stay, whatever it holds.
        for content in ["1", "hello world", "", "2147483646"] {
            std::fs::write(dir.join(LOCK), content).unwrap();
            drop(FolderLock::acquire(&dir).unwrap());
        }
        std::fs::remove_file(dir.join(LOCK)).unwrap();
        std::fs::create_dir(dir.join(LOCK)).unwrap();
        drop(FolderLock::acquire(&dir).unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stray_temporaries_of_dead_writers_go_on_the_next_claim() {
        let dir = std::env::temp_dir().join(format!("tmppi-stray-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let claim = claim_folder(&dir, FolderKind::Dataset).unwrap();
        let stray = [
            temporary_path(&dir.join("shard-00000.safetensors")),
            temporary_picture_path(&dir.join("picture"), "png"),
        ];
        for path in &stray {
            std::fs::write(path, "half").unwrap();
        }
        std::fs::write(dir.join("notes.tmp"), "mine").unwrap();
        drop(claim);
        drop(claim_folder(&dir, FolderKind::Dataset).unwrap());
        for path in &stray {
            assert!(!path.exists(), "{}", path.display());
        }
        assert!(dir.join("notes.tmp").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn finished_folders_are_verified_and_never_taken_for_another_request() {
        let dir = std::env::temp_dir().join(format!("tmppi-finished-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let request = serde_json::json!({"episodes": 2});
        assert_eq!(
            finished_state(&dir, &request).unwrap(),
            FolderState::Unfinished
        );
        std::fs::write(dir.join("report.md"), "# report").unwrap();
        mark_finished(&dir, &request, &["report.md".into()]).unwrap();
        assert_eq!(finished_state(&dir, &request).unwrap(), FolderState::Done);
        let err = finished_state(&dir, &serde_json::json!({"episodes": 3}))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`episodes` = 2") && err.contains("never rewritten"),
            "{err}"
        );
        std::fs::write(dir.join("report.md"), "# edited").unwrap();
        let err = finished_state(&dir, &request).unwrap_err().to_string();
        assert!(
            err.contains("report.md") && err.contains("SHA-256"),
            "{err}"
        );
        mark_unfinished(&dir).unwrap();
        assert_eq!(
            finished_state(&dir, &request).unwrap(),
            FolderState::Unfinished
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn capped_reads_stop_at_the_cap() {
        let dir = std::env::temp_dir().join(format!("tmppi-cap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("small"), "abc").unwrap();
        assert_eq!(read_capped(&dir.join("small"), 3).unwrap(), b"abc");
        let err = read_capped(&dir.join("small"), 2).unwrap_err().to_string();
        assert!(
            err.contains("small") && err.contains("larger than 2 bytes"),
            "{err}"
        );
        if Path::new("/dev/zero").exists() {
            let err = read_capped(Path::new("/dev/zero"), 1 << 20).unwrap_err();
            assert!(err.to_string().contains("character device"), "{err}");
            assert!(sha256_of_file(Path::new("/dev/zero")).is_err());
        }
        // A FIFO is refused without opening it (the open would wait for a writer).
        #[cfg(unix)]
        {
            let fifo = dir.join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status();
            if made.is_ok_and(|s| s.success()) {
                let err = read_capped(&fifo, 1 << 20).unwrap_err().to_string();
                assert!(err.contains("FIFO") && err.contains("fifo"), "{err}");
            }
        }
        // A folder is named as one.
        let err = read_capped(&dir, 1 << 20).unwrap_err().to_string();
        assert!(err.contains("a folder, not a regular file"), "{err}");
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
        assert_eq!(read_verified(&path, &sum, 64).unwrap(), b"some bytes");
        std::fs::write(&path, b"some bytez").unwrap();
        let err = read_verified(&path, &sum, 64).unwrap_err().to_string();
        assert!(
            err.contains("shard.bin") && err.contains("SHA-256"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
