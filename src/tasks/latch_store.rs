//! Latch state file: the latched stops that need an operator's reset, kept across restarts in the state directory.
//!
//! Hazard (F5): a latched pose stop held only in memory is released by a crash, a watchdog kill
//! or `systemctl restart`. Every change of the set of latches that need a manual release is
//! written here, and at start the daemon restores them (the core then holds them until an
//! operator reset). The rules:
//! - The write is atomic and durable: a temporary file in the same directory, `fsync`, `rename`
//!   over the old file, `fsync` of the directory. A crash at any point leaves either the old or
//!   the new file, never a mix.
//! - The file is versioned (`format`, `version`) and carries the sha256 of its latch list, so a
//!   truncated, hand-edited or bit-rotted file is recognised as such.
//! - Absence is not clearance: once a host has had a state file (the marker file is written
//!   next to it at the first start), a missing, unreadable, corrupt or unknown-version file
//!   restores as [`Restored::Lost`], which the core turns into a latch of its own: stopped,
//!   reset needed, logged clearly. Only a state directory with neither file is a first start.
//!
//! The payload type is the core's (`T`); this module only frames, writes and reads it.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write as _};
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::config::sha256_hex;

/// The state file's name inside the state directory.
pub const FILE_NAME: &str = "latches.json";
/// Written once, at the first start on this host: from then on a missing state file means it
/// was lost, not that there never was one.
pub const MARKER_NAME: &str = "latches.initialized";
/// The `format` field of every state file.
pub const FORMAT: &str = "cellguard-latches";
/// The version this build writes and the only one it reads.
pub const VERSION: u32 = 1;

/// The file as written: a header and the latch list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatchFile<T> {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`VERSION`] for files this build writes.
    pub version: u32,
    /// Wall-clock time of the write, RFC 3339 (a label for people; never used for timing).
    pub written_at: String,
    /// sha256 (hex) of the JSON of `latches`, as written.
    pub latches_sha256: String,
    /// The latches that need a manual release.
    pub latches: Vec<T>,
}

/// What the state directory said at start.
#[derive(Debug, Clone, PartialEq)]
pub enum Restored<T> {
    /// Neither the state file nor the marker exists: this host never ran cellguard with this
    /// state directory.
    FirstStart,
    /// The file was read and is intact (the list may be empty).
    Latches(Vec<T>),
    /// The host had a state file and it cannot be trusted: the daemon must start latched.
    Lost {
        /// What was wrong, for the log and the status document.
        reason: String,
    },
}

/// Why the state directory cannot be used at all.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// Creating the directory, writing, syncing or renaming failed.
    #[error("latch state in {dir}: {what}")]
    Io {
        /// The state directory.
        dir: PathBuf,
        /// The step that failed.
        what: &'static str,
        /// The I/O error.
        #[source]
        source: io::Error,
    },
    /// The latch list could not be serialized (cannot happen for the core's types).
    #[error("latch state: cannot serialize the latches")]
    Serialize(#[source] serde_json::Error),
}

/// The state directory and its files.
#[derive(Debug, Clone)]
pub struct LatchStore {
    dir: PathBuf,
}

impl LatchStore {
    /// A store in `dir` (created on the first write).
    pub fn new(dir: impl Into<PathBuf>) -> LatchStore {
        LatchStore { dir: dir.into() }
    }

    /// The state directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The state file's path.
    pub fn path(&self) -> PathBuf {
        self.dir.join(FILE_NAME)
    }

    fn marker(&self) -> PathBuf {
        self.dir.join(MARKER_NAME)
    }

    /// Reads the state file (see the module doc for what counts as lost).
    pub fn restore<T: DeserializeOwned + Serialize>(&self) -> Restored<T> {
        let path = self.path();
        let bytes = match fs::read(&path) {
            Ok(bytes) => bytes,
            Err(err) if err.kind() == io::ErrorKind::NotFound => {
                return if self.marker().exists() {
                    Restored::Lost {
                        reason: format!(
                            "{} is missing although this host had one ({} exists)",
                            path.display(),
                            MARKER_NAME
                        ),
                    }
                } else {
                    Restored::FirstStart
                };
            }
            Err(err) => {
                return Restored::Lost {
                    reason: format!("{} is unreadable: {err}", path.display()),
                };
            }
        };
        match parse::<T>(&bytes) {
            Ok(latches) => Restored::Latches(latches),
            Err(why) => Restored::Lost {
                reason: format!("{} is corrupt: {why}", path.display()),
            },
        }
    }

    /// Writes `latches` atomically and durably, and the marker when it is missing.
    pub fn write<T: Serialize>(&self, latches: &[T], written_at: &str) -> Result<(), StoreError> {
        let io = |what: &'static str| {
            let dir = self.dir.clone();
            move |source| StoreError::Io { dir, what, source }
        };
        fs::create_dir_all(&self.dir).map_err(io("cannot create the state directory"))?;
        let text = render(latches, written_at)?;
        let tmp = self.dir.join(format!(".{FILE_NAME}.tmp"));
        {
            let mut file = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .open(&tmp)
                .map_err(io("cannot create the temporary state file"))?;
            file.write_all(text.as_bytes())
                .map_err(io("cannot write the temporary state file"))?;
            file.sync_all()
                .map_err(io("cannot fsync the temporary state file"))?;
        }
        fs::rename(&tmp, self.path()).map_err(io("cannot rename the state file into place"))?;
        if !self.marker().exists() {
            let mut marker =
                File::create(self.marker()).map_err(io("cannot create the marker file"))?;
            marker
                .write_all(b"cellguard has kept latch state in this directory; a missing latches.json now means it was lost\n")
                .and_then(|()| marker.sync_all())
                .map_err(io("cannot write the marker file"))?;
        }
        // The rename (and the marker) are durable only once the directory entry is.
        File::open(&self.dir)
            .and_then(|d| d.sync_all())
            .map_err(io("cannot fsync the state directory"))?;
        Ok(())
    }
}

/// The file's text for `latches`.
pub fn render<T: Serialize>(latches: &[T], written_at: &str) -> Result<String, StoreError> {
    /// [`LatchFile`] borrowing its list.
    #[derive(Serialize)]
    struct Out<'a, T> {
        format: &'a str,
        version: u32,
        written_at: &'a str,
        latches_sha256: String,
        latches: &'a [T],
    }
    let list = serde_json::to_string(latches).map_err(StoreError::Serialize)?;
    let file = Out {
        format: FORMAT,
        version: VERSION,
        written_at,
        latches_sha256: sha256_hex(list.as_bytes()),
        latches,
    };
    let mut text = serde_json::to_string_pretty(&file).map_err(StoreError::Serialize)?;
    text.push('\n');
    Ok(text)
}

/// Parses and checks a state file's bytes.
pub fn parse<T: DeserializeOwned + Serialize>(bytes: &[u8]) -> Result<Vec<T>, String> {
    // The header first, so an unknown version is reported as such rather than as a shape error.
    #[derive(Deserialize)]
    struct Header {
        format: Option<String>,
        version: Option<u32>,
    }
    let header: Header =
        serde_json::from_slice(bytes).map_err(|e| format!("not a JSON object: {e}"))?;
    if header.format.as_deref() != Some(FORMAT) {
        return Err(format!(
            "format is {:?}, expected {FORMAT:?}",
            header.format
        ));
    }
    match header.version {
        Some(VERSION) => {}
        other => {
            return Err(format!(
                "version {other:?} is not supported (this build reads {VERSION})"
            ));
        }
    }
    let file: LatchFile<T> =
        serde_json::from_slice(bytes).map_err(|e| format!("unexpected content: {e}"))?;
    let list = serde_json::to_string(&file.latches).map_err(|e| e.to_string())?;
    if sha256_hex(list.as_bytes()) != file.latches_sha256 {
        return Err("the latch list does not match its sha256 (edited or damaged)".to_owned());
    }
    Ok(file.latches)
}

/// The writer task: writes the latest latch list published on `latches` whenever it changes,
/// off the control loop (an `fsync` can take long on a bad disk and must not delay a
/// decision). Latest wins: a burst of changes is written once, with the newest list. When the
/// sender is dropped (shutdown) the newest list is written before the task ends. A failed write
/// is logged and counted and retried at the next change; it never stops the daemon, since the
/// latch itself is held in memory and the robot stays stopped.
pub async fn run_writer<T>(
    store: LatchStore,
    mut latches: tokio::sync::watch::Receiver<Vec<T>>,
    metrics: std::sync::Arc<crate::metrics::Metrics>,
) where
    T: Serialize + Clone + Send + Sync + std::fmt::Debug + 'static,
{
    // `changed` still reports a value sent just before the sender was dropped; it fails only
    // once the newest value has been seen, so the last list is always written.
    while latches.changed().await.is_ok() {
        let list = latches.borrow_and_update().clone();
        let store = store.clone();
        let written_at = crate::tasks::reload::wall_clock_now();
        let count = list.len();
        let result = tokio::task::spawn_blocking(move || store.write(&list, &written_at)).await;
        match result {
            Ok(Ok(())) => {
                metrics.latch_state_writes.inc();
                tracing::debug!(latches = count, "latch state written");
            }
            Ok(Err(err)) => {
                metrics.latch_state_write_errors.inc();
                tracing::error!(error = %format!("{err:#}"), "cannot write the latch state file; a restart now would not restore the current latches");
            }
            Err(err) => {
                metrics.latch_state_write_errors.inc();
                tracing::error!(error = %err, "latch state writer panicked");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Entry {
        class: String,
        cause: String,
    }

    fn entry(class: &str) -> Entry {
        Entry {
            class: class.to_owned(),
            cause: format!("{class} cause"),
        }
    }

    fn temp(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "cellguard-latch-store-{tag}-{}",
            std::process::id()
        ));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_fresh_directory_is_a_first_start_then_round_trips() {
        let dir = temp("roundtrip");
        let store = LatchStore::new(dir.join("nested"));
        assert_eq!(store.restore::<Entry>(), Restored::FirstStart);
        store
            .write(&[entry("pose_stop")], "2026-12-15T00:00:00Z")
            .expect("write");
        assert_eq!(
            store.restore::<Entry>(),
            Restored::Latches(vec![entry("pose_stop")])
        );
        store
            .write::<Entry>(&[], "2026-12-15T00:00:01Z")
            .expect("write");
        assert_eq!(store.restore::<Entry>(), Restored::Latches(vec![]));
        // No temporary file is left behind.
        let names: Vec<String> = fs::read_dir(store.dir())
            .expect("dir")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn a_missing_file_on_a_host_that_had_one_is_lost_not_clear() {
        let dir = temp("missing");
        let store = LatchStore::new(&dir);
        store.write::<Entry>(&[], "t").expect("write");
        fs::remove_file(store.path()).expect("remove");
        assert!(matches!(store.restore::<Entry>(), Restored::Lost { .. }));
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn corrupt_truncated_edited_and_future_files_are_lost() {
        let good = render(&[entry("pose_stop")], "t").expect("render");
        let edited = good.replace("pose_stop cause", "nothing");
        let future = good.replace("\"version\": 1", "\"version\": 2");
        let other = good.replace(FORMAT, "something-else");
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("empty", Vec::new()),
            ("truncated", good.as_bytes()[..good.len() / 2].to_vec()),
            ("garbage", vec![0xff, 0x00, 0x13]),
            ("edited", edited.into_bytes()),
            ("future version", future.into_bytes()),
            ("other format", other.into_bytes()),
            ("not an object", b"[1, 2]".to_vec()),
        ];
        for (what, bytes) in cases {
            assert!(parse::<Entry>(&bytes).is_err(), "{what} was accepted");
        }
        assert_eq!(
            parse::<Entry>(good.as_bytes()).expect("good"),
            vec![entry("pose_stop")]
        );
        // On disk, a corrupt file restores as lost even without the marker.
        let dir = temp("corrupt");
        fs::create_dir_all(&dir).expect("dir");
        let store = LatchStore::new(&dir);
        fs::write(store.path(), "{ not json").expect("write");
        assert!(matches!(store.restore::<Entry>(), Restored::Lost { .. }));
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn an_unwritable_directory_is_an_error() {
        let dir = temp("unwritable");
        fs::create_dir_all(&dir).expect("dir");
        // A regular file where the directory should be.
        let blocked = dir.join("file");
        fs::write(&blocked, "x").expect("write");
        let store = LatchStore::new(blocked.join("state"));
        assert!(store.write::<Entry>(&[], "t").is_err());
        let _ = fs::remove_dir_all(dir);
    }
}
