//! GPU encoder (WGSL over the buffer pool). See `docs/ARCHITECTURE.md`.
