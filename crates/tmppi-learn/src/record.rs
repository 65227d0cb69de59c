//! Records that carry the SHA-256 of their own content: a dataset's `manifest.json`
//! and a model's card (`config.json`). Their data files are checked against the
//! checksums the record lists; the record itself is checked against its
//! `content_sha256`, so an edited field (a shard's `successes`, the mppi `samples`,
//! a model's `epochs_run` or `best_validation_loss`) is found when the record is read,
//! never believed.
//!
//! The checksum is of the record's canonical content without that field: compact JSON,
//! the keys of every object sorted, numbers as read back (so how the file is laid out
//! does not matter, what it says does).
//!
//! ```
//! use tmppi_learn::record::{open, seal};
//!
//! let text = seal(&serde_json::json!({ "epochs_run": 3 }), "card.json").unwrap();
//! let back: serde_json::Value = open(&text, "card.json".as_ref(), "train it again").unwrap();
//! assert_eq!(back["epochs_run"], 3);
//! let edited = text.replacen("\"epochs_run\": 3", "\"epochs_run\": 30", 1);
//! assert!(open::<serde_json::Value>(&edited, "card.json".as_ref(), "train it again").is_err());
//! ```

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::LearnError;
use crate::files::sha256_hex;

/// The field of a sealed record that holds the SHA-256 of the rest of it.
pub const CONTENT_SHA256: &str = "content_sha256";

/// The canonical bytes of `value`: compact JSON with the keys of every object sorted.
fn canonical(value: &Value, out: &mut Vec<u8>) {
    match value {
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            out.push(b'{');
            for (i, key) in keys.into_iter().enumerate() {
                if i > 0 {
                    out.push(b',');
                }
                out.extend(serde_json::to_vec(key).expect("a string serialises"));
                out.push(b':');
                canonical(&map[key], out);
            }
            out.push(b'}');
        }
        Value::Array(items) => {
            out.push(b'[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push(b',');
                }
                canonical(item, out);
            }
            out.push(b']');
        }
        other => out.extend(serde_json::to_vec(other).expect("a value serialises")),
    }
}

/// The SHA-256 of the canonical content of the object `value`.
fn content_sha256(value: &Value) -> String {
    let mut bytes = Vec::new();
    canonical(value, &mut bytes);
    sha256_hex(&bytes)
}

/// The identity of `record`: the SHA-256 of its canonical content (as [`seal`] records
/// it, without a [`CONTENT_SHA256`] of its own), so that what was made from it can name
/// exactly which record it was.
pub fn identity(record: &impl Serialize) -> String {
    let value = serde_json::to_string(record)
        .and_then(|text| serde_json::from_str::<Value>(&text))
        .unwrap_or(Value::Null);
    let value = match value {
        Value::Object(mut map) => {
            map.remove(CONTENT_SHA256);
            Value::Object(map)
        }
        other => other,
    };
    content_sha256(&value)
}

/// `record` (which serialises as a JSON object) as the text of a sealed record, pretty
/// JSON with a final newline and its [`CONTENT_SHA256`]; `source` names it in errors.
pub fn seal(record: &impl Serialize, source: &str) -> Result<String, LearnError> {
    let parse = |e: serde_json::Error| LearnError::Parse {
        source_name: source.into(),
        message: e.to_string(),
    };
    // Through the text, so that the numbers are the ones a reader parses back (an f32
    // is written as its shortest decimal).
    let text = serde_json::to_string(record).map_err(parse)?;
    let mut value: Value = serde_json::from_str(&text).map_err(parse)?;
    let Value::Object(map) = &mut value else {
        return Err(LearnError::Parse {
            source_name: source.into(),
            message: "a record is a JSON object".into(),
        });
    };
    // The record's own layout (a struct's fields in their order), the checksum last; a
    // record sealed before is sealed again without its old checksum.
    let pretty = match map.remove(CONTENT_SHA256) {
        Some(_) => serde_json::to_string_pretty(&value),
        None => serde_json::to_string_pretty(record),
    }
    .map_err(parse)?;
    let sha256 = content_sha256(&value);
    let body = pretty
        .trim_end()
        .strip_suffix('}')
        .unwrap_or("{")
        .trim_end();
    let comma = if body == "{" { "" } else { "," };
    Ok(format!(
        "{body}{comma}\n  \"{CONTENT_SHA256}\": \"{sha256}\"\n}}\n"
    ))
}

/// Parses the sealed record `text` of the file `path` as a `T`, once its content is
/// what its [`CONTENT_SHA256`] says; else an error naming the file, with `remake` (how
/// to make it again) as the way out.
pub fn open<T: DeserializeOwned>(text: &str, path: &Path, remake: &str) -> Result<T, LearnError> {
    let parse = |e: serde_json::Error| LearnError::Parse {
        source_name: path.display().to_string(),
        message: e.to_string(),
    };
    let corrupt = |reason: String| LearnError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let mut value: Value = serde_json::from_str(text).map_err(parse)?;
    let recorded = match &mut value {
        Value::Object(map) => map.remove(CONTENT_SHA256),
        _ => return Err(corrupt("is not a JSON object".into())),
    };
    let Some(Value::String(recorded)) = recorded else {
        return Err(corrupt(format!(
            "records no SHA-256 of its own content (`{CONTENT_SHA256}`), so what it says \
             cannot be trusted: {remake}"
        )));
    };
    let found = content_sha256(&value);
    if found != recorded {
        return Err(corrupt(format!(
            "its content does not match the SHA-256 it records (`{CONTENT_SHA256}`): the \
             file was edited or is damaged, and what it says is not believed; {remake}"
        )));
    }
    serde_json::from_value(value).map_err(parse)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Card {
        epochs_run: usize,
        best_validation_loss: f64,
        sigma: Vec<f32>,
        nested: std::collections::BTreeMap<String, u64>,
    }

    fn card() -> Card {
        Card {
            epochs_run: 7,
            best_validation_loss: 0.25,
            sigma: vec![0.1, 1.0 / 3.0, 1e-7],
            nested: [("b".to_string(), 2), ("a".to_string(), u64::MAX)].into(),
        }
    }

    #[test]
    fn a_sealed_record_opens_whatever_its_layout_but_not_once_edited() {
        let path = Path::new("config.json");
        let text = seal(&card(), "config.json").unwrap();
        assert!(text.ends_with("}\n") && text.contains(CONTENT_SHA256));
        // The struct's order, the checksum last.
        assert!(text.starts_with("{\n  \"epochs_run\": 7,"), "{text}");
        assert!(
            text.lines().rev().nth(1).unwrap().contains(CONTENT_SHA256),
            "{text}"
        );
        assert_eq!(open::<Card>(&text, path, "again").unwrap(), card());
        // Sealed twice, the same text; laid out otherwise, the same content.
        assert_eq!(seal(&card(), "x").unwrap(), text);
        let compact: Value = serde_json::from_str(&text).unwrap();
        let compact = serde_json::to_string(&compact).unwrap();
        assert_eq!(open::<Card>(&compact, path, "again").unwrap(), card());
        // Any edited value, or the checksum gone: refused, naming the file.
        for (from, to) in [
            ("\"epochs_run\": 7", "\"epochs_run\": 70"),
            (
                "\"best_validation_loss\": 0.25",
                "\"best_validation_loss\": 0.125",
            ),
            ("0.33333334", "0.33333333"),
            ("\"a\": 18446744073709551615", "\"a\": 1"),
        ] {
            assert!(text.contains(from), "{from}: {text}");
            let err = open::<Card>(&text.replacen(from, to, 1), path, "train it again")
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("config.json")
                    && err.contains("does not match the SHA-256")
                    && err.contains("train it again"),
                "{err}"
            );
        }
        let mut value: Value = serde_json::from_str(&text).unwrap();
        value.as_object_mut().unwrap().remove(CONTENT_SHA256);
        let err = open::<Card>(&value.to_string(), path, "train it again")
            .unwrap_err()
            .to_string();
        assert!(err.contains("records no SHA-256"), "{err}");
        // Sealing an opened-up record again gives a good one (what a deliberate edit does).
        value["epochs_run"] = 9.into();
        let resealed = seal(&value, "x").unwrap();
        assert_eq!(open::<Card>(&resealed, path, "").unwrap().epochs_run, 9);
        let twice = seal(&serde_json::from_str::<Value>(&resealed).unwrap(), "x").unwrap();
        assert_eq!(twice, resealed);
        // An empty record is one too.
        let empty = seal(&serde_json::json!({}), "x").unwrap();
        assert_eq!(
            open::<Value>(&empty, path, "").unwrap(),
            serde_json::json!({})
        );
    }
}
