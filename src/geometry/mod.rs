//! Separation geometry (pure): robot link capsules, human body capsules, minimum distance with witness points.
