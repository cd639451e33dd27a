//! The subset of OpenCV-flavoured YAML (`%YAML:1.0`) that EuRoC's `sensor.yaml` uses: `key:
//! scalar`, `key: [a, b, ...]` flow sequences that may span lines, and nested mappings by
//! indentation (`T_BS:` then indented `rows`, `cols`, `data`), addressed as `T_BS.data`.
//!
//! Hand-written because YAML 1.2 parsers (serde_yaml_ng) reject OpenCV's `%YAML:1.0` directive
//! (the standard spelling has a space); the subset is small, and a line parser lets errors name
//! the line.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use geometry::CalibrationError;

use crate::DatasetError;

#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Value {
    Scalar(String),
    List(Vec<String>),
}

/// Parsed fields: dotted key → (1-based line, value).
#[derive(Debug)]
pub(crate) struct YamlFields {
    path: PathBuf,
    fields: HashMap<String, (usize, Value)>,
}

impl YamlFields {
    pub(crate) fn parse(text: &str, path: &Path) -> Result<Self, DatasetError> {
        let mut fields = HashMap::new();
        // Open mappings: (indent, key).
        let mut parents: Vec<(usize, String)> = Vec::new();
        let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
        while let Some((line, raw)) = lines.next() {
            let content = strip_comment(raw).trim_end();
            let trimmed = content.trim_start();
            if trimmed.is_empty() || trimmed.starts_with('%') || trimmed == "---" {
                continue;
            }
            if trimmed.starts_with("- ") || trimmed == "-" {
                // Block sequences: no field we read uses them.
                continue;
            }
            let indent = content.len() - trimmed.len();
            let Some((key, rest)) = trimmed.split_once(':') else {
                return Err(DatasetError::malformed(
                    path,
                    line,
                    format!("expected `key: value`, found `{trimmed}`"),
                ));
            };
            while parents.last().is_some_and(|(i, _)| *i >= indent) {
                parents.pop();
            }
            let key = key.trim();
            let full_key = parents
                .iter()
                .map(|(_, k)| k.as_str())
                .chain([key])
                .collect::<Vec<_>>()
                .join(".");
            let rest = rest.trim();
            if rest.is_empty() || rest.starts_with("!!") {
                parents.push((indent, key.to_string()));
                continue;
            }
            let value = if let Some(list) = rest.strip_prefix('[') {
                let mut body = list.to_string();
                while !body.contains(']') {
                    let Some((_, next)) = lines.next() else {
                        return Err(DatasetError::malformed(
                            path,
                            line,
                            format!("`{key}`: `[` is never closed"),
                        ));
                    };
                    body.push(' ');
                    body.push_str(strip_comment(next));
                }
                let (items, after) = body.split_once(']').unwrap_or((&body, ""));
                if !after.trim().is_empty() {
                    return Err(DatasetError::malformed(
                        path,
                        line,
                        format!("`{key}`: unexpected `{}` after `]`", after.trim()),
                    ));
                }
                let items: Vec<String> = items.split(',').map(|s| s.trim().to_string()).collect();
                // `[]` and a trailing comma leave one empty item.
                let items = match items.as_slice() {
                    [only] if only.is_empty() => Vec::new(),
                    [.., last] if last.is_empty() => items[..items.len() - 1].to_vec(),
                    _ => items,
                };
                Value::List(items)
            } else {
                Value::Scalar(rest.trim_matches(['"', '\'']).to_string())
            };
            fields.insert(full_key, (line, value));
        }
        Ok(Self {
            path: path.to_path_buf(),
            fields,
        })
    }

    fn missing(&self, key: &str) -> DatasetError {
        CalibrationError::Missing {
            path: self.path.clone(),
            field: key.to_string(),
        }
        .into()
    }

    pub(crate) fn scalar(&self, key: &str) -> Option<(usize, &str)> {
        match self.fields.get(key) {
            Some((line, Value::Scalar(s))) => Some((*line, s)),
            _ => None,
        }
    }

    /// An optional number.
    pub(crate) fn number(&self, key: &str) -> Result<Option<f64>, DatasetError> {
        match self.fields.get(key) {
            None => Ok(None),
            Some((line, Value::Scalar(s))) => self.parse_number(key, *line, s).map(Some),
            Some((line, Value::List(_))) => Err(DatasetError::malformed(
                &self.path,
                *line,
                format!("`{key}` is a list, expected a number"),
            )),
        }
    }

    /// A required list of numbers whose length is one of `lengths`.
    pub(crate) fn numbers(&self, key: &str, lengths: &[usize]) -> Result<Vec<f64>, DatasetError> {
        let Some((line, value)) = self.fields.get(key) else {
            return Err(self.missing(key));
        };
        let Value::List(items) = value else {
            return Err(DatasetError::malformed(
                &self.path,
                *line,
                format!("`{key}` is a scalar, expected a list [..]"),
            ));
        };
        if !lengths.contains(&items.len()) {
            let expected: Vec<String> = lengths.iter().map(usize::to_string).collect();
            return Err(DatasetError::malformed(
                &self.path,
                *line,
                format!(
                    "`{key}` has {} values, expected {}",
                    items.len(),
                    expected.join(" or ")
                ),
            ));
        }
        items
            .iter()
            .map(|item| self.parse_number(key, *line, item))
            .collect()
    }

    fn parse_number(&self, key: &str, line: usize, text: &str) -> Result<f64, DatasetError> {
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(CalibrationError::NotANumber {
                path: self.path.clone(),
                line,
                field: key.to_string(),
                value: text.to_string(),
            }
            .into()),
        }
    }

    pub(crate) fn line_of(&self, key: &str) -> usize {
        self.fields.get(key).map_or(0, |(line, _)| *line)
    }
}

fn strip_comment(line: &str) -> &str {
    let mut quote = None;
    for (i, ch) in line.char_indices() {
        match (ch, quote) {
            ('"' | '\'', None) => quote = Some(ch),
            (c, Some(q)) if c == q => quote = None,
            ('#', None) => return &line[..i],
            _ => {}
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "%YAML:1.0\n# c\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1, 2,\n         3, 4]\nrate_hz: 20\nintrinsics: [458.654, 457.296] #fu, fv\nlabel: \"a # b\"\nempty: []\n";

    #[test]
    fn nested_keys_and_multiline_lists() {
        let y = YamlFields::parse(SAMPLE, Path::new("s.yaml")).unwrap();
        assert_eq!(
            y.numbers("T_BS.data", &[4]).unwrap(),
            vec![1.0, 2.0, 3.0, 4.0]
        );
        assert_eq!(y.number("T_BS.rows").unwrap(), Some(4.0));
        assert_eq!(y.number("rate_hz").unwrap(), Some(20.0));
        assert_eq!(y.line_of("rate_hz"), 9);
        assert_eq!(
            y.numbers("intrinsics", &[2]).unwrap(),
            vec![458.654, 457.296]
        );
        assert_eq!(y.scalar("label"), Some((11, "a # b")));
        assert_eq!(y.numbers("empty", &[0]).unwrap(), Vec::<f64>::new());
    }

    #[test]
    fn errors_name_field_and_line() {
        let y = YamlFields::parse(SAMPLE, Path::new("s.yaml")).unwrap();
        let err = y.numbers("intrinsics", &[4]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "s.yaml:10: `intrinsics` has 2 values, expected 4"
        );
        let err = y.numbers("distortion_coefficients", &[4]).unwrap_err();
        assert!(err.to_string().contains("distortion_coefficients"), "{err}");
        let bad = SAMPLE.replace("3, 4]", "3, x]");
        let y = YamlFields::parse(&bad, Path::new("s.yaml")).unwrap();
        let err = y.numbers("T_BS.data", &[4]).unwrap_err();
        assert!(
            err.to_string().contains(":7:") && err.to_string().contains("`x`"),
            "{err}"
        );
        let err = YamlFields::parse("a: [1, 2\nb: 3\n", Path::new("u.yaml")).unwrap_err();
        assert!(err.to_string().starts_with("u.yaml:1:"), "{err}");
        let err = YamlFields::parse("a: 1\njunk\n", Path::new("u.yaml")).unwrap_err();
        assert!(err.to_string().starts_with("u.yaml:2:"), "{err}");
    }
}
