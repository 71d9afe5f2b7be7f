//! Raw robot inputs -> π0.5 model inputs, matching the reference pipelines
//! (openpi_client / lerobot 0.6.1) bit for bit where that is possible:
//!
//! * [`image`]: decode, resize-with-pad as the producer does it (PIL-exact for openpi_client,
//!   torch bilinear for lerobot's in-model resize), uint8 -> f32 [-1, 1] C×H×W.
//! * [`prompt`]: `Task: …, State: …;\nAction: ` prompt, HF tokenizer or
//!   SentencePiece `.model` ([`sentencepiece`]), pad/truncate.
//! * [`normalize`]: lerobot processor stats or openpi `norm_stats.json`.
//! * [`eagle`]: GR00T N1.5's inputs (torchvision bicubic tiles, Eagle 2.5 chat prompt, Qwen2
//!   tokenizer, GR00T min-max state).
//!
//! No tensor library: everything is plain `Vec<f32>` / `Vec<i64>` so any
//! backend can take the buffers.

pub mod eagle;
pub mod error;
pub mod image;
pub mod normalize;
pub mod prompt;
pub mod sentencepiece;

pub use error::{PreprocessError, Result, Warning};
pub use image::{
    decode_image, load_image, pil_resize_bilinear, pil_resize_bilinear_with, resize_with_pad,
    resize_with_pad_with, to_model_image, torch_resize_bicubic_aa, torch_resize_with_pad,
    ImagePreprocessor, ModelImage, PilVersion, ResizeMethod, RgbImage, MAX_DECODED_IMAGE_BYTES,
};
pub use normalize::{GrootProcessor, NormMode, Normalizer, RelativeActions};
pub use prompt::{discretize_state, format_prompt, PromptFormat, PromptTokenizer, Tokenized};
pub use sentencepiece::{SentencePiece, SpmError};
