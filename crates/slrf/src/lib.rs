//! SLRF.
