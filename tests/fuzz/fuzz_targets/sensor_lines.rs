//! Fuzz target: the skeleton port. Arbitrary bytes go through the line framer (in chunks whose
//! sizes the input picks, and with a small line limit so the too-long path is reached) and
//! every complete line through `decode_line`. Nothing may panic; an accepted message must
//! encode again to a line that decodes.
#![no_main]

use cellguard::protocol::sensor::{Line, LineFramer, decode_line, encode_line};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, data)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk).max(1);
    for mut framer in [LineFramer::new(), LineFramer::with_max(512)] {
        let mut lines = Vec::new();
        for piece in data.chunks(chunk) {
            framer.push(piece, &mut lines);
        }
        for line in lines {
            if let Line::Complete(bytes) = line
                && let Ok(message) = decode_line(&bytes)
            {
                let again = encode_line(&message);
                let back = decode_line(&again[..again.len() - 1]);
                assert!(back.is_ok(), "re-encoded message does not decode: {back:?}");
            }
        }
    }
});
