//! Where a checkpoint comes from, for every front end (`vla` and the Python package alike): a
//! local directory or a Hugging Face hub id resolved through the hub cache ([`resolve`]), and
//! the [`LoadOptions`](vla_robot::LoadOptions) its own files leave open ([`load_options`]).
//!
//! Kept out of `vla-robot` so that a controller's one dependency carries no HTTP client.

pub mod options;
pub mod source;

pub use options::load_options;
pub use source::{hub_cache_dir, is_repo_id, resolve, resolve_tokenizer_repo};
