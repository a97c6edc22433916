//! Every CSV the coordinator serves (`results.csv`, `boundaries.csv`, `ledger.csv`) is
//! written by this one writer: fields quoted per RFC 4180 where they need it (the `csv`
//! crate: a comma, a quote or a line break inside a field stays inside it), and a text
//! field that a spreadsheet would run as a formula neutralised.
//!
//! Neutralising: a field that starts with `=`, `+`, `-`, `@`, a tab or a carriage return
//! and is *not* a number gets a leading `'` (OWASP's advice for CSV injection). Numbers
//! are left as written, so a negative energy stays a number a reader parses; every
//! number the coordinator writes comes from `f64`/`i64` formatting, never from a user.
//! Lines end in `\n` (as they always have here; every CSV reader accepts it).

/// A CSV being written, handed out in pieces (`take`) for streaming or whole (`finish`).
pub struct CsvOut {
    w: csv::Writer<Vec<u8>>,
}

impl Default for CsvOut {
    fn default() -> Self {
        CsvOut::new()
    }
}

/// `field` as a spreadsheet may safely open it (see the module's comment).
pub fn neutral(field: &str) -> std::borrow::Cow<'_, str> {
    let risky = field.starts_with(['=', '+', '-', '@', '\t', '\r']);
    if risky && field.parse::<f64>().is_err() {
        std::borrow::Cow::Owned(format!("'{field}"))
    } else {
        std::borrow::Cow::Borrowed(field)
    }
}

impl CsvOut {
    pub fn new() -> CsvOut {
        CsvOut { w: Self::writer() }
    }

    fn writer() -> csv::Writer<Vec<u8>> {
        csv::WriterBuilder::new()
            .quote_style(csv::QuoteStyle::Necessary)
            .terminator(csv::Terminator::Any(b'\n'))
            .flexible(true)
            .from_writer(Vec::new())
    }

    /// One row (the header is a row like any other).
    pub fn row<S: AsRef<str>>(&mut self, fields: impl IntoIterator<Item = S>) {
        // Writing into a Vec cannot fail, and every field is valid UTF-8.
        self.w.write_record(fields.into_iter().map(|f| neutral(f.as_ref()).into_owned())).expect("CSV into memory");
    }

    /// Bytes written so far (flushed out of the writer's own buffer to count them).
    pub fn written(&mut self) -> usize {
        self.w.flush().expect("CSV into memory");
        self.w.get_ref().len()
    }

    /// What is written so far, taken out (the writer goes on empty).
    pub fn take(&mut self) -> String {
        let w = std::mem::replace(&mut self.w, Self::writer());
        let bytes = w.into_inner().map_err(|e| e.to_string()).expect("CSV into memory");
        String::from_utf8(bytes).expect("CSV of UTF-8 fields")
    }

    /// The whole CSV.
    pub fn finish(mut self) -> String {
        self.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Vec<Vec<String>> {
        csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(text.as_bytes())
            .records()
            .map(|r| r.unwrap().iter().map(String::from).collect())
            .collect()
    }

    #[test]
    fn fields_with_commas_quotes_and_newlines_stay_one_field() {
        let mut c = CsvOut::new();
        c.row(["a,b", "say \"hi\"", "two\nlines", "plain"]);
        c.row(["1", "2", "3", "4"]);
        let text = c.finish();
        assert_eq!(text.lines().next().unwrap(), "\"a,b\",\"say \"\"hi\"\"\",\"two");
        let back = read(&text);
        assert_eq!(back, vec![vec!["a,b", "say \"hi\"", "two\nlines", "plain"], vec!["1", "2", "3", "4"]]);
    }

    #[test]
    fn formulas_are_neutralised_and_numbers_are_not() {
        let mut c = CsvOut::new();
        c.row(["=HYPERLINK(\"http://x\")", "+1+2", "@SUM(A1)", "-cmd", "\tx", "-1.5e-3", "+2", "-7", "x=1"]);
        let back = read(&c.finish());
        assert_eq!(
            back[0],
            vec!["'=HYPERLINK(\"http://x\")", "'+1+2", "'@SUM(A1)", "'-cmd", "'\tx", "-1.5e-3", "+2", "-7", "x=1"]
        );
    }

    #[test]
    fn taking_pieces_gives_the_same_text_as_finishing() {
        let mut whole = CsvOut::new();
        let mut pieces = CsvOut::new();
        let mut text = String::new();
        for k in 0..100 {
            let row = [k.to_string(), format!("v{k}")];
            whole.row(&row);
            pieces.row(&row);
            if k % 7 == 0 {
                text.push_str(&pieces.take());
            }
        }
        text.push_str(&pieces.finish());
        assert_eq!(text, whole.finish());
    }
}
