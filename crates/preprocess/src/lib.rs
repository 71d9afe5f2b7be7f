//! Raw robot inputs -> π0.5 model inputs, matching the reference pipelines
//! (openpi_client / lerobot 0.6.1) bit for bit where that is possible:
//!
//! * [`image`]: decode, PIL-exact bilinear resize-with-pad, uint8 -> f32 [-1, 1] C×H×W.
//! * [`prompt`]: `Task: …, State: …;\nAction: ` prompt, HF tokenizer or
//!   SentencePiece `.model` ([`sentencepiece`]), pad/truncate.
//! * [`normalize`]: lerobot processor stats or openpi `norm_stats.json`.
//!
//! No tensor library: everything is plain `Vec<f32>` / `Vec<i64>` so any
//! backend can take the buffers.

pub mod error;
pub mod image;
pub mod normalize;
pub mod prompt;
pub mod sentencepiece;

pub use error::{PreprocessError, Result, Warning};
pub use image::{
    decode_image, load_image, pil_resize_bilinear, pil_resize_bilinear_with, resize_with_pad,
    resize_with_pad_with, to_model_image, ImagePreprocessor, ModelImage, PilVersion, RgbImage,
    MAX_DECODED_IMAGE_BYTES,
};
pub use normalize::{NormMode, Normalizer};
pub use prompt::{discretize_state, format_prompt, PromptTokenizer, Tokenized};
pub use sentencepiece::{SentencePiece, SpmError};
