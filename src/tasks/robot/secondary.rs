//! What the script socket says back: the secondary (30002) or primary (30001) stream the
//! controller writes on the socket cellguard sends its programs on. Pure: bytes in, the facts
//! the program check needs out (`ur-protocols.md` §3.2).
//!
//! Both ports stream robot state at 10 Hz; its `RobotModeData` says whether a program runs.
//! Only the primary port also carries robot messages, among them the runtime exceptions of a
//! program the controller refused (`script_port = 30001` to get their text into the cause).
//! The sub-package layout follows the controller version (`primary::Layout`). A package that
//! does not decode is counted and skipped by its length; a length that cannot be a package
//! means the framing is lost, and the caller reconnects the socket to find it again. Never
//! panics on what the controller (or anything posing as one) sends.

use crate::protocol::primary::{self, Layout, Package, RobotMessage, SubPackage};

/// One fact from the stream.
#[derive(Debug, Clone, PartialEq)]
pub enum Seen {
    /// A robot state package's `RobotModeData`: whether a program runs (or is paused).
    ProgramRunning {
        /// `program_running`.
        running: bool,
        /// `program_paused`.
        paused: bool,
    },
    /// A script syntax or runtime error (primary port only).
    RuntimeException {
        /// Script line.
        line: u32,
        /// Script column.
        column: u32,
        /// The controller's text.
        text: String,
    },
}

/// What one [`SecondaryStream::feed`] found.
#[derive(Debug, Default, PartialEq)]
pub struct Fed {
    /// The facts, in stream order.
    pub seen: Vec<Seen>,
    /// Packages that did not decode (skipped by their length).
    pub decode_errors: u64,
    /// The framing is lost (a length no package can have): the buffer was dropped and the
    /// socket should be reconnected.
    pub framing_lost: bool,
}

/// The decoder state of one script socket.
#[derive(Debug)]
pub struct SecondaryStream {
    layout: Layout,
    buf: Vec<u8>,
}

/// Most bytes kept waiting for the rest of a package (a real package is a few kB; the
/// decoder refuses lengths above `primary::MAX_PACKAGE_LEN` anyway).
const MAX_BUFFERED: usize = primary::MAX_PACKAGE_LEN + 64 * 1024;

impl SecondaryStream {
    /// A decoder for a controller of this version; `None` before 3.0 (CB2 speaks another
    /// protocol: the program check then relies on RTDE alone).
    pub fn new(major: u32, minor: u32) -> Option<SecondaryStream> {
        Some(SecondaryStream {
            layout: Layout::for_version(major, minor)?,
            buf: Vec::new(),
        })
    }

    /// Feeds bytes read from the socket.
    pub fn feed(&mut self, bytes: &[u8]) -> Fed {
        let mut fed = Fed::default();
        self.buf.extend_from_slice(bytes);
        let mut used = 0;
        loop {
            let rest = &self.buf[used..];
            match Package::decode_with(rest, self.layout) {
                Ok(None) => break,
                Ok(Some((package, n))) => {
                    used += n;
                    see(package, &mut fed.seen);
                }
                Err(_) => {
                    fed.decode_errors += 1;
                    match package_len(rest) {
                        // A well-framed package with bad contents: skip it.
                        Some(n) if n <= rest.len() => used += n,
                        _ => {
                            fed.framing_lost = true;
                            self.buf.clear();
                            return fed;
                        }
                    }
                }
            }
        }
        self.buf.drain(..used);
        if self.buf.len() > MAX_BUFFERED {
            fed.framing_lost = true;
            self.buf.clear();
        }
        fed
    }
}

/// The outer length of the package at the start of `buf`, if it is one a package can have.
fn package_len(buf: &[u8]) -> Option<usize> {
    let len = i32::from_be_bytes(buf.get(..4)?.try_into().ok()?);
    let len = usize::try_from(len).ok()?;
    (5..=primary::MAX_PACKAGE_LEN).contains(&len).then_some(len)
}

fn see(package: Package, out: &mut Vec<Seen>) {
    match package {
        Package::RobotState(subs) => {
            for sub in subs {
                if let SubPackage::RobotMode(m) = sub {
                    out.push(Seen::ProgramRunning {
                        running: m.program_running,
                        paused: m.program_paused,
                    });
                }
            }
        }
        Package::RobotMessage(RobotMessage::RuntimeException {
            line, column, text, ..
        }) => out.push(Seen::RuntimeException { line, column, text }),
        Package::RobotMessage(_) | Package::Other { .. } => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::primary::RobotModeData;

    fn state(running: bool, layout: Layout) -> Vec<u8> {
        let mut out = Vec::new();
        Package::RobotState(vec![SubPackage::RobotMode(RobotModeData {
            program_running: running,
            ..RobotModeData::default()
        })])
        .encode_with(layout, &mut out);
        out
    }

    fn exception() -> Vec<u8> {
        let mut out = Vec::new();
        Package::RobotMessage(RobotMessage::RuntimeException {
            timestamp: 1,
            source: -2,
            line: 3,
            column: 5,
            text: "compile_error_name_not_found:movez:".into(),
        })
        .encode(&mut out);
        out
    }

    #[test]
    fn states_and_exceptions_in_any_split_and_each_layout() {
        for (major, minor) in [(3, 1), (3, 4), (5, 11)] {
            let layout = Layout::for_version(major, minor).unwrap();
            let mut bytes = state(false, layout);
            bytes.extend(exception());
            bytes.extend(state(true, layout));
            let mut s = SecondaryStream::new(major, minor).unwrap();
            let mut seen = Vec::new();
            for chunk in bytes.chunks(7) {
                let fed = s.feed(chunk);
                assert_eq!((fed.decode_errors, fed.framing_lost), (0, false));
                seen.extend(fed.seen);
            }
            assert_eq!(
                seen,
                vec![
                    Seen::ProgramRunning {
                        running: false,
                        paused: false
                    },
                    Seen::RuntimeException {
                        line: 3,
                        column: 5,
                        text: "compile_error_name_not_found:movez:".into()
                    },
                    Seen::ProgramRunning {
                        running: true,
                        paused: false
                    },
                ],
                "{major}.{minor}"
            );
        }
        assert!(
            SecondaryStream::new(1, 8).is_none(),
            "CB2 is another protocol"
        );
    }

    #[test]
    fn a_bad_package_is_skipped_and_a_lost_framing_is_reported() {
        let mut s = SecondaryStream::new(5, 11).unwrap();
        // A robot state whose mode sub-package is too short for the layout.
        let mut bad = state(true, Layout::V3_0);
        bad.extend(state(true, Layout::V3_5));
        let fed = s.feed(&bad);
        assert_eq!(fed.decode_errors, 1);
        assert!(!fed.framing_lost);
        assert_eq!(fed.seen.len(), 1, "the good package after it still counts");
        // Garbage where a length should be.
        let fed = s.feed(&[0xff, 0xff, 0xff, 0xff, 16, 1, 2, 3]);
        assert!(fed.framing_lost);
        assert_eq!(fed.decode_errors, 1);
        // After the caller reconnects, a fresh stream decodes again.
        assert_eq!(s.feed(&state(false, Layout::V3_5)).seen.len(), 1);
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut s = SecondaryStream::new(3, 2).unwrap();
        let mut x: u32 = 0x9e37_79b9;
        for _ in 0..2000 {
            let chunk: Vec<u8> = (0..64)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 17;
                    x ^= x << 5;
                    x as u8
                })
                .collect();
            let _ = s.feed(&chunk);
        }
    }
}
