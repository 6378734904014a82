//! The default depth processor: the pure point-cloud pipeline per camera, with background
//! calibrations loaded from files at start (the only file I/O of ingestion).
//!
//! Background calibration files are depth-port captures of the empty cell (the same
//! framing, e.g. `nc -l 7701 > cam0-background.frames` while the sender runs); they are read
//! once when the sensors task binds and need a restart to change.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::perception::extrinsics::Extrinsics;
use crate::perception::pointcloud::{Background, CameraCloud, CloudSettings};
use crate::perception::range_image::RangeImage;
use crate::protocol::sensor::{DecodeError, DepthEncoding, DepthFrame, decode_depth_frame};

use super::{CameraConfig, DepthProcessor, SensorsError};

/// Largest calibration file read (a few hundred frames).
const MAX_BACKGROUND_FILE_BYTES: u64 = 512 * 1024 * 1024;
/// Largest single frame in a calibration file.
const MAX_BACKGROUND_FRAME_BYTES: usize = 64 * 1024 * 1024;

#[derive(Debug)]
struct Slot {
    extrinsics: Extrinsics,
    cloud: CameraCloud,
}

/// The pipeline of every camera.
#[derive(Debug)]
pub struct CloudProcessor {
    settings: CloudSettings,
    backgrounds: BTreeMap<String, Background>,
    cameras: Mutex<BTreeMap<String, Arc<Mutex<Slot>>>>,
}

impl CloudProcessor {
    /// Builds the pipeline and loads every configured background file.
    pub fn new(settings: CloudSettings, cameras: &[CameraConfig]) -> Result<Self, SensorsError> {
        let mut backgrounds = BTreeMap::new();
        for camera in cameras {
            if let Some((path, tolerance)) = &camera.depth.background {
                let bg = load_background(path, *tolerance, MAX_BACKGROUND_FRAME_BYTES)?;
                backgrounds.insert(camera.id.clone(), bg);
            }
        }
        Ok(CloudProcessor {
            settings,
            backgrounds,
            cameras: Mutex::new(BTreeMap::new()),
        })
    }

    fn slot(&self, camera: &CameraConfig) -> Arc<Mutex<Slot>> {
        let mut map = self.cameras.lock().unwrap_or_else(|p| p.into_inner());
        let fresh = || {
            Arc::new(Mutex::new(Slot {
                extrinsics: camera.spec.extrinsics,
                cloud: CameraCloud::new(
                    camera.spec.extrinsics,
                    camera.depth.centre,
                    self.backgrounds.get(&camera.id).cloned(),
                ),
            }))
        };
        let slot = map.entry(camera.id.clone()).or_insert_with(fresh).clone();
        // A reload that moved the camera rebuilds its state (the ray table is rebuilt lazily).
        let stale = slot
            .lock()
            .map(|s| s.extrinsics != camera.spec.extrinsics)
            .unwrap_or(true);
        if stale {
            let replacement = fresh();
            map.insert(camera.id.clone(), replacement.clone());
            return replacement;
        }
        slot
    }
}

impl DepthProcessor for CloudProcessor {
    fn process(
        &self,
        camera: &CameraConfig,
        frame: &DepthFrame<'_>,
    ) -> Result<Vec<[f32; 3]>, DecodeError> {
        let slot = self.slot(camera);
        let mut slot = slot.lock().unwrap_or_else(|p| p.into_inner());
        slot.cloud.process(&self.settings, frame)
    }

    fn free_space(&self, camera: &CameraConfig, frame: &DepthFrame<'_>) -> Option<RangeImage> {
        let slot = self.slot(camera);
        let mut slot = slot.lock().unwrap_or_else(|p| p.into_inner());
        slot.cloud.range_image(&self.settings, frame)
    }
}

/// Learns a background from a file of depth frames.
pub fn load_background(
    path: &Path,
    tolerance_mm: u16,
    max_frame: usize,
) -> Result<Background, SensorsError> {
    let err = |detail: String| SensorsError::Background {
        path: PathBuf::from(path),
        detail,
    };
    let meta = std::fs::metadata(path).map_err(|e| err(e.to_string()))?;
    if meta.len() > MAX_BACKGROUND_FILE_BYTES {
        return Err(err(format!("{} bytes is too large", meta.len())));
    }
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let mut at = 0;
    let mut size = None;
    let mut frames: Vec<&[u8]> = Vec::new();
    while at < bytes.len() {
        match decode_depth_frame(&bytes[at..], max_frame) {
            Ok(Some((frame, used))) => {
                at += used;
                if frame.header.kind != "depth" {
                    continue;
                }
                if frame.header.encoding != Some(DepthEncoding::U16leMm) {
                    return Err(err("background frames must be u16le_mm".into()));
                }
                let s = (frame.header.width, frame.header.height);
                if size.is_some_and(|x| x != s) {
                    return Err(err("frames of different sizes".into()));
                }
                size = Some(s);
                frames.push(frame.payload);
            }
            Ok(None) => break,
            Err(e) => return Err(err(e.to_string())),
        }
    }
    let Some((w, h)) = size else {
        return Err(err("no depth frames in the file".into()));
    };
    Ok(Background::learn(w, h, frames, tolerance_mm))
}
