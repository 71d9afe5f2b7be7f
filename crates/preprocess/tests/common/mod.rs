//! Helpers shared by the reference tests.

use serde_json::Value;
use vla_preprocess::Tokenized;

/// `got` has exactly the case's `tokens`, `mask` and `truncated` (as the reference wrote them).
pub fn assert_tokenized_as(got: &Tokenized, case: &Value, task: &str) {
    let want: Vec<i64> = case["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    let mask: Vec<bool> = case["mask"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_bool().unwrap())
        .collect();
    assert_eq!(got.tokens, want, "{task:?}");
    assert_eq!(got.mask, mask, "{task:?}");
    assert_eq!(
        got.truncated,
        case["truncated"].as_bool().unwrap(),
        "{task:?}"
    );
}
