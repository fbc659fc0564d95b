//! The campus datasets: PoIs (`human.csv`), road graph (`map.graphml`) and grid distance table
//! (`pair_dis_dict_grid200.json`). Formats are described in `data/README.md` and ENV.md §2.
//!
//! All parsers take the file text plus the path it came from (used only in error messages) and
//! never panic on malformed content: every problem is a [`DataError`] naming the file and the
//! line/column or key.

mod error;
mod graphml;
mod grid;
mod poi;

pub use error::{DataError, ValueIssue};
pub use graphml::{parse_graphml, RoadEdge, RoadGraph, RoadNode, GRAPHML_NS};
pub use grid::{parse_grid_table, GridTable};
pub use poi::{parse_pois, PoiRecord, POI_HEADER};

/// A canonical decimal OSM id: ASCII digits only, no sign, no leading zeros (except `"0"`), fits in
/// `u64`.
pub(crate) fn parse_osm_id(text: &str) -> Option<u64> {
    let canonical = !text.is_empty()
        && text.bytes().all(|b| b.is_ascii_digit())
        && (text == "0" || !text.starts_with('0'));
    if canonical {
        text.parse().ok()
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn osm_ids() {
        assert_eq!(parse_osm_id("0"), Some(0));
        assert_eq!(parse_osm_id("4764229184"), Some(4764229184));
        assert_eq!(parse_osm_id(&u64::MAX.to_string()), Some(u64::MAX));
        for bad in [
            "",
            "01",
            "+1",
            "-1",
            "1.0",
            " 1",
            "18446744073709551616",
            "1e3",
        ] {
            assert_eq!(parse_osm_id(bad), None, "{bad:?}");
        }
    }
}
