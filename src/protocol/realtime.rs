//! Realtime interface codec (TCP 30003): the fixed-layout packets of 1108/1116/1140/1220 bytes.
