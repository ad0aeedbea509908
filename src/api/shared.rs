//! What the HTTP and gRPC front-ends do alike, so that both refuse the same input with the same words.

use crate::error::Error;
use crate::observe::Viewpoint;

/// Characters of client input a message echoes at most.
const ECHO_CHARS: usize = 64;

/// Client input as a message may echo it: at most [`ECHO_CHARS`] characters, then `…`, with control and
/// other invisible characters escaped, so a message stays short and prints as what it is.
pub fn quote(text: &str) -> String {
    let mut quoted: String = text
        .chars()
        .take(ECHO_CHARS)
        .flat_map(char::escape_debug)
        .collect();
    if text.chars().nth(ECHO_CHARS).is_some() {
        quoted.push('…');
    }
    quoted
}

/// A message fit for the wire: every backquoted or double-quoted part (where messages, ours and the
/// deserialiser's, echo input) shortened by [`quote`], and the deserialiser's Rust type names replaced by
/// what they mean in JSON.
pub fn public_message(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(512));
    let mut rest = message;
    while let Some(start) = rest.find(['`', '"']) {
        let delimiter = &rest[start..start + 1];
        let Some(length) = rest[start + 1..].find(delimiter) else {
            break;
        };
        out.push_str(&plain_words(&rest[..start]));
        let inner = &rest[start + 1..start + 1 + length];
        out.push_str(delimiter);
        if inner.chars().nth(ECHO_CHARS).is_some() || inner.chars().any(char::is_control) {
            out.push_str(&quote(inner));
        } else {
            out.push_str(inner);
        }
        out.push_str(delimiter);
        rest = &rest[start + 2 + length..];
    }
    let tail: String = rest.chars().take(4 * ECHO_CHARS).collect();
    out.push_str(&plain_words(&tail));
    if rest.chars().nth(4 * ECHO_CHARS).is_some() {
        out.push('…');
    }
    out
}

/// serde names the Rust type it expected ("expected usize", "expected struct LabelJson"); clients know
/// JSON types.
fn plain_words(text: &str) -> String {
    let words: Vec<&str> = text.split(' ').collect();
    let mut out: Vec<String> = Vec::with_capacity(words.len());
    let mut i = 0;
    while i < words.len() {
        let (bare, trailing) = split_punctuation(words[i]);
        let named_type = matches!(bare, "struct" | "enum")
            && trailing.is_empty()
            && words.get(i + 1).is_some_and(|w| is_type_name(w));
        if named_type {
            let (_, after) = split_punctuation(words[i + 1]);
            let meaning = if bare == "enum" {
                "a documented value"
            } else {
                "an object"
            };
            out.push(format!("{meaning}{after}"));
            i += 2;
            continue;
        }
        let meaning = match bare {
            "usize" | "u64" | "u32" | "u16" | "u8" => Some("a non-negative integer"),
            "isize" | "i64" | "i32" | "i16" | "i8" => Some("an integer"),
            "f64" | "f32" => Some("a number"),
            "bool" => Some("a boolean"),
            _ => None,
        };
        out.push(match meaning {
            Some(meaning) => format!("{meaning}{trailing}"),
            // Unquoted input too: the deserialiser prefixes the path to the field it failed at.
            None if words[i].chars().nth(ECHO_CHARS).is_some() => quote(words[i]),
            None => words[i].to_owned(),
        });
        i += 1;
    }
    out.join(" ")
}

fn split_punctuation(word: &str) -> (&str, &str) {
    let end = word.trim_end_matches([',', '.', ';', ':', ')']).len();
    word.split_at(end)
}

fn is_type_name(word: &str) -> bool {
    let (bare, _) = split_punctuation(word);
    bare.starts_with(|c: char| c.is_ascii_uppercase())
        && bare.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Pairs crops with the viewpoints given for them (all or none).
pub fn with_viewpoints<T>(
    crops: Vec<T>,
    viewpoints: Vec<Viewpoint>,
) -> Result<Vec<(T, Option<Viewpoint>)>, Error> {
    if viewpoints.is_empty() {
        return Ok(crops.into_iter().map(|c| (c, None)).collect());
    }
    if viewpoints.len() != crops.len() {
        return Err(Error::InvalidRequest(format!(
            "{} viewpoints for {} crops; give one per crop or none",
            viewpoints.len(),
            crops.len()
        )));
    }
    Ok(crops
        .into_iter()
        .zip(viewpoints.into_iter().map(Some))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_json_types_and_echo_little_input() {
        assert_eq!(
            public_message("invalid type: integer `-3`, expected usize at line 1 column 20"),
            "invalid type: integer `-3`, expected a non-negative integer at line 1 column 20"
        );
        assert_eq!(
            public_message("label: invalid type: sequence, expected struct LabelJson"),
            "label: invalid type: sequence, expected an object"
        );
        assert_eq!(
            public_message("expected enum Selection, or f32."),
            "expected a documented value, or a number."
        );
        let long = "x".repeat(500);
        for message in [
            format!("unknown field `{long}`, expected `label`"),
            format!("{long}: unknown field"),
            format!("no route for GET /{long}"),
        ] {
            let public = public_message(&message);
            assert!(!public.contains(&"x".repeat(65)), "{public}");
            assert!(public.contains('…'), "{public}");
        }
        assert_eq!(quote("a\nb\u{202E}"), "a\\nb\\u{202e}");
    }
}
