//! The campus datasets: PoIs (`human.csv`), road graph (`map.graphml`) and grid distance table
//! (`pair_dis_dict_grid200.json`). Formats are described in `data/README.md` and ENV.md §2.
//!
//! All parsers take the file text plus the path it came from (used only in error messages) and
//! never panic on malformed content: every problem is a [`DataError`] naming the file and the
//! line/column or key.

mod error;
mod poi;

pub use error::{DataError, ValueIssue};
pub use poi::{parse_pois, PoiRecord, POI_HEADER};
