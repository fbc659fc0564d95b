//! Coordinate frames: WGS-84 lon/lat ↔ campus metres ↔ local NED.
//!
//! The **campus frame** (the code's "pygame xy") is a plain linear scaling of the bounding box, not a
//! map projection: x grows **southward** from the north edge, y grows **eastward** from the west edge,
//! z is height. The scaling uses the *unrounded* geodesic extents `max_dis_x`, `max_dis_y`; the area
//! used for bounds checks and normalisation is `[0, round(max_dis_x)] × [0, round(max_dis_y)]`
//! (docs/environment.md §2.1, §11.12).
//!
//! The **local NED frame** is what an autopilot reports (`LOCAL_POSITION_NED`): north, east, down
//! from an origin. With the origin at campus point `(x0, y0, 0)`: `n = −(x − x0)`, `e = y − y0`,
//! `d = −z`.

/// A campus bounding box and its metre extents.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CampusFrame {
    /// Longitude of the lower-left (south-west) corner, degrees.
    pub ll_lon: f64,
    /// Latitude of the lower-left corner, degrees.
    pub ll_lat: f64,
    /// Longitude of the upper-right (north-east) corner, degrees.
    pub ur_lon: f64,
    /// Latitude of the upper-right corner, degrees.
    pub ur_lat: f64,
    /// WGS-84 geodesic length of the west edge (N–S extent), m, unrounded.
    pub max_dis_x: f64,
    /// WGS-84 geodesic length of the south edge (E–W extent), m, unrounded.
    pub max_dis_y: f64,
}

impl CampusFrame {
    /// Purdue University: (−86.93, 40.4203) – (−86.9103, 40.4313).
    pub const PURDUE: CampusFrame = CampusFrame {
        ll_lon: -86.93,
        ll_lat: 40.4203,
        ur_lon: -86.9103,
        ur_lat: 40.4313,
        max_dis_x: 1221.4710883988212,
        max_dis_y: 1671.8995666382975,
    };

    /// NCSU: (−78.6988, 35.7651) – (−78.6628, 35.7896).
    pub const NCSU: CampusFrame = CampusFrame {
        ll_lon: -78.6988,
        ll_lat: 35.7651,
        ur_lon: -78.6628,
        ur_lat: 35.7896,
        max_dis_x: 2718.3945272795013,
        max_dis_y: 3255.4913305859623,
    };

    /// Rounded N–S extent `max_x = round(max_dis_x)`, m (half away from zero; no extent here is
    /// near a half metre, so Python's banker's rounding agrees).
    pub fn max_x(&self) -> f64 {
        libm::round(self.max_dis_x)
    }

    /// Rounded E–W extent `max_y = round(max_dis_y)`, m.
    pub fn max_y(&self) -> f64 {
        libm::round(self.max_dis_y)
    }

    /// (lon, lat) in degrees → campus (x, y) in metres.
    #[inline]
    pub fn lonlat_to_xy(&self, lon: f64, lat: f64) -> (f64, f64) {
        let x = -self.max_dis_x * (lat - self.ur_lat) / (self.ur_lat - self.ll_lat);
        let y = self.max_dis_y * (lon - self.ll_lon) / (self.ur_lon - self.ll_lon);
        (x, y)
    }

    /// Campus (x, y) in metres → (lon, lat) in degrees.
    #[inline]
    pub fn xy_to_lonlat(&self, x: f64, y: f64) -> (f64, f64) {
        let lon = y * (self.ur_lon - self.ll_lon) / self.max_dis_y + self.ll_lon;
        let lat = -x * (self.ur_lat - self.ll_lat) / self.max_dis_x + self.ur_lat;
        (lon, lat)
    }
}

/// Mean Earth radius used by osmnx / scikit-learn's haversine nearest-node search, m.
pub const EARTH_RADIUS_M: f64 = 6_371_009.0;

/// Great-circle (haversine) distance between two (lon, lat) points in degrees, in metres.
///
/// Only the ordering matters for the start-node search (docs/environment.md §2.4), which osmnx does with the
/// haversine metric on an unprojected graph.
pub fn haversine_m(lon1: f64, lat1: f64, lon2: f64, lat2: f64) -> f64 {
    let to_rad = core::f64::consts::PI / 180.0;
    let (p1, p2) = (lat1 * to_rad, lat2 * to_rad);
    let dphi = p2 - p1;
    let dlam = (lon2 - lon1) * to_rad;
    let s1 = libm::sin(dphi / 2.0);
    let s2 = libm::sin(dlam / 2.0);
    let h = s1 * s1 + libm::cos(p1) * libm::cos(p2) * s2 * s2;
    let h = if h > 1.0 { 1.0 } else { h };
    2.0 * EARTH_RADIUS_M * libm::asin(libm::sqrt(h))
}

/// A local north-east-down frame anchored at a campus point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NedFrame {
    /// Campus x (southward) of the origin, m.
    pub origin_x: f64,
    /// Campus y (eastward) of the origin, m.
    pub origin_y: f64,
}

impl NedFrame {
    /// NED frame with its origin at the campus frame's north-west corner (x = y = 0).
    pub const CAMPUS_CORNER: NedFrame = NedFrame {
        origin_x: 0.0,
        origin_y: 0.0,
    };

    /// Campus (x, y, z) → NED (north, east, down), m.
    #[inline]
    pub fn campus_to_ned(&self, x: f64, y: f64, z: f64) -> [f64; 3] {
        [-(x - self.origin_x), y - self.origin_y, -z]
    }

    /// NED (north, east, down) → campus (x, y, z), m.
    #[inline]
    pub fn ned_to_campus(&self, n: f64, e: f64, d: f64) -> [f64; 3] {
        [self.origin_x - n, self.origin_y + e, -d]
    }

    /// A campus-frame velocity (vx southward, vy eastward) as NED (v_north, v_east), m/s.
    #[inline]
    pub fn velocity_to_ned(vx: f64, vy: f64) -> [f64; 2] {
        [-vx, vy]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounded_extents() {
        assert_eq!(CampusFrame::PURDUE.max_x(), 1221.0);
        assert_eq!(CampusFrame::PURDUE.max_y(), 1672.0);
        assert_eq!(CampusFrame::NCSU.max_x(), 2718.0);
        assert_eq!(CampusFrame::NCSU.max_y(), 3255.0);
    }

    #[test]
    fn corners_map_to_frame_edges() {
        let f = CampusFrame::PURDUE;
        let (x, y) = f.lonlat_to_xy(f.ll_lon, f.ur_lat);
        assert_eq!((x, y), (0.0, 0.0));
        let (x, y) = f.lonlat_to_xy(f.ur_lon, f.ll_lat);
        assert!((x - f.max_dis_x).abs() < 1e-9 && (y - f.max_dis_y).abs() < 1e-9);
    }

    #[test]
    fn lonlat_roundtrip() {
        for f in [CampusFrame::PURDUE, CampusFrame::NCSU] {
            for &(x, y) in &[(0.0, 0.0), (610.5, 836.0), (1221.0, 1.0), (2000.0, 3000.0)] {
                let (lon, lat) = f.xy_to_lonlat(x, y);
                let (x2, y2) = f.lonlat_to_xy(lon, lat);
                assert!(
                    (x - x2).abs() < 1e-7 && (y - y2).abs() < 1e-7,
                    "{x} {y} {x2} {y2}"
                );
            }
        }
    }

    #[test]
    fn ned_axes() {
        let ned = NedFrame {
            origin_x: 610.5,
            origin_y: 836.0,
        };
        // 10 m south of the origin is 10 m negative north; 5 m east is +5 east; 50 m up is −50 down.
        assert_eq!(ned.campus_to_ned(620.5, 841.0, 50.0), [-10.0, 5.0, -50.0]);
        assert_eq!(ned.ned_to_campus(-10.0, 5.0, -50.0), [620.5, 841.0, 50.0]);
        assert_eq!(NedFrame::velocity_to_ned(3.0, -4.0), [-3.0, -4.0]);
    }

    #[test]
    fn haversine_one_degree_of_latitude() {
        let d = haversine_m(0.0, 0.0, 0.0, 1.0);
        assert!((d - 111_195.08).abs() < 1.0, "{d}");
        assert_eq!(haversine_m(-86.9, 40.4, -86.9, 40.4), 0.0);
    }
}
