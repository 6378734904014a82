//! Dashboard server protocol (TCP 29999): commands and the exact reply strings.
