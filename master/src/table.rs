//! CSV files as the master writes them (`export`, `report`): the `csv` crate with serde rows,
//! floats through [`modbots_common::float_text`], and a header row even when a table is empty.

use anyhow::Context;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A CSV file being written, row by row (rows are streamed, never all held at once).
pub(crate) struct CsvFile {
    writer: csv::Writer<std::fs::File>,
    path: PathBuf,
    rows: usize,
}

impl CsvFile {
    /// Creates (or truncates) `path`.
    pub(crate) fn create(path: &Path) -> anyhow::Result<CsvFile> {
        Ok(CsvFile {
            writer: csv::Writer::from_path(path)
                .with_context(|| format!("cannot write {}", path.display()))?,
            path: path.to_path_buf(),
            rows: 0,
        })
    }

    /// Appends a row (the first one also writes the header, from the row's field names).
    pub(crate) fn row(&mut self, row: &impl Serialize) -> anyhow::Result<()> {
        self.writer
            .serialize(row)
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        self.rows += 1;
        Ok(())
    }

    /// Finishes the file. A file without rows still gets the header of rows of type `R`.
    pub(crate) fn finish<R: Serialize + Default>(mut self) -> anyhow::Result<()> {
        if self.rows == 0 {
            let mut one = csv::Writer::from_writer(Vec::new());
            one.serialize(R::default())?;
            let text = String::from_utf8(one.into_inner()?)?;
            let header = text.lines().next().unwrap_or_default();
            self.writer
                .write_record(header.split(','))
                .with_context(|| format!("cannot write {}", self.path.display()))?;
        }
        self.writer
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use modbots_common::float_text::full_opt;

    #[derive(Serialize, Default)]
    struct Row<'a> {
        name: &'a str,
        #[serde(serialize_with = "full_opt")]
        value: Option<f64>,
    }

    #[test]
    fn rows_are_quoted_when_needed_and_an_empty_table_keeps_its_header() {
        let dir = std::env::temp_dir().join(format!("modbots-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.csv");
        let mut f = CsvFile::create(&path).unwrap();
        for (name, value) in [("a,b", Some(0.1)), ("say \"hi\"", None), ("x", Some(1e-7))] {
            f.row(&Row { name, value }).unwrap();
        }
        f.finish::<Row>().unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "name,value\n\"a,b\",0.1\n\"say \"\"hi\"\"\",\nx,1e-7\n"
        );
        CsvFile::create(&path).unwrap().finish::<Row>().unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "name,value\n");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
