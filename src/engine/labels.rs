//! What a new label may contain. A label is shown to people (dashboards, logs, terminals), put into URLs
//! and file names, and matched byte for byte, so it must be short, printable, and look like what it is:
//! no control characters (a newline forges a log line, an escape recolours a terminal), no bidirectional
//! controls or invisible format characters (a "ball" that is not `ball`), no path separators, no blank
//! ends. Only labels being learned are checked; an existing label is always accepted where it names what to
//! forget, so stores written before a rule existed keep working.

use crate::error::{Error, Result};
use lore_learner::Label;

/// Bytes of UTF-8 per category and per instance.
pub const MAX_LABEL_BYTES: usize = 128;

/// A label that may be learned.
pub fn validate_label(label: &Label) -> Result<()> {
    check_part("category", &label.category)?;
    if let Some(instance) = &label.instance {
        check_part("instance", instance)?;
    }
    Ok(())
}

/// A label that may name something already learned: anything but blank.
pub fn validate_existing_label(label: &Label) -> Result<()> {
    if label.category.trim().is_empty() {
        return Err(Error::InvalidLabel("category must not be empty".into()));
    }
    if label
        .instance
        .as_deref()
        .is_some_and(|i| i.trim().is_empty())
    {
        return Err(Error::InvalidLabel(
            "instance, when given, must not be empty".into(),
        ));
    }
    Ok(())
}

fn check_part(part: &str, text: &str) -> Result<()> {
    let refuse = |why: String| Err(Error::InvalidLabel(format!("{part} {why}")));
    if text.trim().is_empty() {
        return refuse("must not be empty".into());
    }
    if text.len() > MAX_LABEL_BYTES {
        return refuse(format!(
            "is {} bytes long; at most {MAX_LABEL_BYTES} bytes of UTF-8",
            text.len()
        ));
    }
    if text.starts_with(char::is_whitespace) || text.ends_with(char::is_whitespace) {
        return refuse("must not start or end with whitespace".into());
    }
    if text == "." || text == ".." {
        return refuse(format!("must not be `{text}`"));
    }
    let chars: Vec<char> = text.chars().collect();
    for (i, &c) in chars.iter().enumerate() {
        let joiner_between_letters = || {
            let script = |c: Option<&char>| c.is_some_and(|c| !c.is_ascii() && !hidden(*c));
            matches!(c, '\u{200C}' | '\u{200D}')
                && script(i.checked_sub(1).and_then(|j| chars.get(j)))
                && script(chars.get(i + 1))
        };
        if c == '/' || c == '\\' {
            return refuse(format!("must not contain a path separator (`{c}`)"));
        }
        if (c.is_control() || hidden(c) || matches!(c, '\u{2028}' | '\u{2029}'))
            && !joiner_between_letters()
        {
            return refuse(format!(
                "must not contain U+{:04X}: control, bidirectional and invisible format characters \
                 would make the label display as something else",
                u32::from(c)
            ));
        }
    }
    Ok(())
}

/// Characters that change how neighbouring text is displayed, or display as nothing at all. Zero-width
/// joiners are listed too but allowed between two letters of scripts (and emoji) that need them.
fn hidden(c: char) -> bool {
    matches!(c,
        '\u{00AD}' // soft hyphen
        | '\u{034F}' // combining grapheme joiner
        | '\u{061C}' // Arabic letter mark
        | '\u{115F}' | '\u{1160}' | '\u{3164}' | '\u{FFA0}' // Hangul fillers
        | '\u{17B4}' | '\u{17B5}' // Khmer inherent vowels
        | '\u{180B}'..='\u{180F}' // Mongolian variation selectors and vowel separator
        | '\u{200B}'..='\u{200F}' // zero-width space, (non-)joiner, directional marks
        | '\u{202A}'..='\u{202E}' // bidirectional embeddings and overrides
        | '\u{2060}'..='\u{206F}' // word joiner, invisible operators, bidirectional isolates
        | '\u{FEFF}' // zero-width no-break space
        | '\u{FFF9}'..='\u{FFFB}' // interlinear annotation
        | '\u{1D173}'..='\u{1D17A}' // musical formatting
        | '\u{E0000}'..='\u{E007F}' // tags
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn category(text: &str) -> Result<()> {
        validate_label(&Label::category(text))
    }

    #[test]
    fn ordinary_labels_pass() {
        for ok in [
            "ball",
            "red ball",
            "Tasse (blau)",
            "玩具车",
            "café",
            "v1.2",
            "...",
            "مى‌خواهم",
            "👩\u{200D}🔬",
            &"x".repeat(MAX_LABEL_BYTES),
        ] {
            assert!(category(ok).is_ok(), "{ok:?}");
            assert!(
                validate_label(&Label::instance("cup", ok)).is_ok(),
                "{ok:?}"
            );
        }
    }

    #[test]
    fn labels_that_display_as_something_else_are_refused() {
        let long = "x".repeat(MAX_LABEL_BYTES + 1);
        let long_multibyte = "é".repeat(MAX_LABEL_BYTES / 2 + 1);
        for bad in [
            "",
            "   ",
            " ball",
            "ball ",
            "ball\u{3000}",
            "ball\n",
            "ba\nll",
            "ball\0",
            "\u{1b}[31mball",
            "ball\u{85}",
            "ball\u{7f}",
            "\u{202E}llab",
            "ball\u{2066}",
            "ba\u{200B}ll",
            "ba\u{200D}ll",
            "\u{FEFF}ball",
            "ball\u{2028}",
            "a/b",
            "a\\b",
            ".",
            "..",
            &long,
            &long_multibyte,
        ] {
            let refused = category(bad).expect_err(bad);
            assert_eq!(refused.code(), "invalid_label", "{bad:?}");
            assert!(
                validate_label(&Label::instance("cup", bad)).is_err(),
                "{bad:?}"
            );
            // The message never echoes the label itself.
            if bad.len() > 3 {
                assert!(!refused.to_string().contains(bad), "{refused}");
            }
        }
    }

    #[test]
    fn an_existing_label_only_needs_to_be_non_blank() {
        let long = "x".repeat(100_000);
        assert!(validate_existing_label(&Label::category(long.as_str())).is_ok());
        assert!(validate_existing_label(&Label::instance("cup", "a/b\n")).is_ok());
        assert!(validate_existing_label(&Label::category(" ")).is_err());
        assert!(validate_existing_label(&Label::instance("cup", "")).is_err());
    }
}
