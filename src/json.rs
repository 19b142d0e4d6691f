//! Reading a JSON file the user may have edited (a sweep's points.json and point summaries,
//! sweep.json, a log's summary line): the error names the field that is wrong by its path
//! (`points[1].seed: invalid type: string "x", expected u64 at line 1 column 459`), where
//! serde_json alone gives only the line and column.

use serde::de::DeserializeOwned;

/// `text` as a `T`; the error is serde_json's, led by the path of the field it is about
/// (nothing is added for an error of the document as a whole, such as a syntax error at the
/// top level).
///
/// A document that reads costs what `serde_json::from_str` does: the path is tracked only in
/// a second reading, after the first failed.
pub fn from_str<T: DeserializeOwned>(text: &str) -> Result<T, String> {
    serde_json::from_str(text).map_err(|plain| {
        let de = &mut serde_json::Deserializer::from_str(text);
        // Read again, the value may pass: what failed was after it (trailing characters).
        serde_path_to_error::deserialize::<_, T>(de).map_or_else(with_path, |_| plain.to_string())
    })
}

/// `value` as a `T`, the error led by the field's path as for [`from_str`].
pub fn from_value<T: DeserializeOwned>(value: &serde_json::Value) -> Result<T, String> {
    T::deserialize(value).map_err(|plain| {
        serde_path_to_error::deserialize::<_, T>(value)
            .map_or_else(with_path, |_| plain.to_string())
    })
}

/// serde_json's message, led by the field's path where it is about a value (a type, a missing
/// field); a syntax error or a cut-off document has its line and column, and a path there
/// would end in `?`.
fn with_path(e: serde_path_to_error::Error<serde_json::Error>) -> String {
    let path = e.path().to_string();
    let inner = e.into_inner();
    match path.as_str() {
        _ if inner.classify() != serde_json::error::Category::Data => inner.to_string(),
        "" | "." => inner.to_string(),
        _ => format!("{path}: {inner}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    struct Point {
        seed: u64,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    struct File {
        points: Vec<Point>,
    }

    #[test]
    fn an_error_names_the_field_by_its_path() {
        let e = from_str::<File>(r#"{"points": [{"seed": 1}, {"seed": "x"}]}"#).unwrap_err();
        assert!(
            e.starts_with("points[1].seed: invalid type: string \"x\", expected u64"),
            "{e}"
        );
        let e = from_str::<File>(r#"{"points": [{}]}"#).unwrap_err();
        assert!(e.starts_with("points[0]: missing field `seed`"), "{e}");
    }

    #[test]
    fn a_document_error_is_serde_json_s_own() {
        assert_eq!(
            from_str::<File>(r#"{"points": []}"#).unwrap(),
            File { points: vec![] }
        );
        let e = from_str::<File>("[1").unwrap_err();
        assert!(!e.starts_with('.') && e.contains("line 1 column"), "{e}");
        let e = from_str::<File>(r#"{"points": [{"seed": 1"#).unwrap_err();
        assert!(e.starts_with("EOF while parsing"), "{e}");
        let e = from_str::<File>(r#"{"points": []} x"#).unwrap_err();
        assert!(e.starts_with("trailing characters"), "{e}");
    }
}
