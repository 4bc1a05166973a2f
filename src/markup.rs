//! Escaping for the XML-based files the tool writes (URDF, MJCF, SVG): names and labels come from user data
//! (category folders, scene files), and a `<`, `&` or `"` in them must not break the file.

use std::borrow::Cow;

/// `text` with the five XML special characters replaced by entities, valid both as element text and
/// inside a double- or single-quoted attribute value. Borrows when nothing needs escaping.
pub fn escape_xml(text: &str) -> Cow<'_, str> {
    if !text.contains(['&', '<', '>', '"', '\'']) {
        return Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 16);
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    Cow::Owned(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specials_become_entities_and_plain_text_is_borrowed() {
        assert_eq!(
            escape_xml(r#"a<b & "c" 'd'>"#),
            "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;"
        );
        assert!(matches!(escape_xml("mug_1"), Cow::Borrowed(_)));
    }
}
