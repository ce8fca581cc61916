//! The end-to-end tests of the whole stack, deterministic closed-loop
//! episodes, in one test binary (see `tests/Cargo.toml`).

mod observer;
mod paper;
mod planner;
mod recording;
