//! WGS84 geodetic coordinates to and from a local East-North-Up frame about a datum.
//!
//! The ellipsoid maths comes from the `map_3d` crate (ECEF round trip with WGS84 constants);
//! this module adds the datum type, degree/radian handling and input validation.

use map_3d::Ellipsoid;

/// Why a geodetic conversion was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeoError {
    #[error("{what} is not finite ({value})")]
    NonFinite { what: &'static str, value: f64 },
    #[error("latitude {lat_deg}° is outside [-90, 90]")]
    LatitudeOutOfRange { lat_deg: f64 },
    #[error("longitude {lon_deg}° is outside [-180, 360]")]
    LongitudeOutOfRange { lon_deg: f64 },
}

/// A geodetic position on the WGS84 ellipsoid, in degrees and metres above the ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LatLonAlt {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default)]
    pub alt_m: f64,
}

impl LatLonAlt {
    /// A checked geodetic position: finite, latitude within [-90, 90] degrees.
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Result<Self, GeoError> {
        let p = Self {
            lat_deg,
            lon_deg,
            alt_m,
        };
        p.validate()?;
        Ok(p)
    }

    /// Checks that the position is finite and the latitude is in range.
    pub fn validate(&self) -> Result<(), GeoError> {
        finite("latitude", self.lat_deg)?;
        finite("longitude", self.lon_deg)?;
        finite("altitude", self.alt_m)?;
        if !(-90.0..=90.0).contains(&self.lat_deg) {
            return Err(GeoError::LatitudeOutOfRange {
                lat_deg: self.lat_deg,
            });
        }
        if !(-180.0..=360.0).contains(&self.lon_deg) {
            return Err(GeoError::LongitudeOutOfRange {
                lon_deg: self.lon_deg,
            });
        }
        Ok(())
    }
}

/// A point in the local East-North-Up frame, in metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Enu {
    pub east_m: f64,
    pub north_m: f64,
    pub up_m: f64,
}

/// The origin of the local ENU world frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Datum {
    origin: LatLonAlt,
}

impl Datum {
    /// A datum at a checked geodetic origin.
    pub fn new(origin: LatLonAlt) -> Result<Self, GeoError> {
        origin.validate()?;
        Ok(Self { origin })
    }

    pub fn origin(&self) -> LatLonAlt {
        self.origin
    }

    /// The ENU coordinates of a geodetic point about this datum.
    pub fn to_enu(&self, p: LatLonAlt) -> Result<Enu, GeoError> {
        p.validate()?;
        let o = self.origin;
        let (east_m, north_m, up_m) = map_3d::geodetic2enu(
            p.lat_deg.to_radians(),
            p.lon_deg.to_radians(),
            p.alt_m,
            o.lat_deg.to_radians(),
            o.lon_deg.to_radians(),
            o.alt_m,
            Ellipsoid::WGS84,
        );
        Ok(Enu {
            east_m,
            north_m,
            up_m,
        })
    }

    /// The geodetic coordinates of an ENU point about this datum.
    pub fn to_geodetic(&self, p: Enu) -> Result<LatLonAlt, GeoError> {
        finite("east", p.east_m)?;
        finite("north", p.north_m)?;
        finite("up", p.up_m)?;
        let o = self.origin;
        let (lat, lon, alt_m) = map_3d::enu2geodetic(
            p.east_m,
            p.north_m,
            p.up_m,
            o.lat_deg.to_radians(),
            o.lon_deg.to_radians(),
            o.alt_m,
            Ellipsoid::WGS84,
        );
        let mut lon_deg = lon.to_degrees();
        // Keep longitudes in the datum's half-turn so that a round trip gives back the input.
        if lon_deg - o.lon_deg > 180.0 {
            lon_deg -= 360.0;
        } else if lon_deg - o.lon_deg < -180.0 {
            lon_deg += 360.0;
        }
        LatLonAlt::new(lat.to_degrees(), lon_deg, alt_m)
    }
}

/// Earth-centred, Earth-fixed coordinates of a geodetic point, in metres.
pub fn ecef_from_geodetic(p: LatLonAlt) -> Result<[f64; 3], GeoError> {
    p.validate()?;
    let (x, y, z) = map_3d::geodetic2ecef(
        p.lat_deg.to_radians(),
        p.lon_deg.to_radians(),
        p.alt_m,
        Ellipsoid::WGS84,
    );
    Ok([x, y, z])
}

fn finite(what: &'static str, value: f64) -> Result<(), GeoError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(GeoError::NonFinite { what, value })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lla(lat_deg: f64, lon_deg: f64, alt_m: f64) -> LatLonAlt {
        LatLonAlt::new(lat_deg, lon_deg, alt_m).unwrap()
    }

    /// Checks one geodetic point against its published ENU value and the round trip.
    fn check(datum: LatLonAlt, p: LatLonAlt, want: [f64; 3], tol_m: f64) {
        let d = Datum::new(datum).unwrap();
        let enu = d.to_enu(p).unwrap();
        let got = [enu.east_m, enu.north_m, enu.up_m];
        for i in 0..3 {
            assert!(
                (got[i] - want[i]).abs() <= tol_m,
                "axis {i}: got {got:?}, want {want:?}"
            );
        }
        let back = d.to_geodetic(enu).unwrap();
        // 1e-9 degree is about 0.1 mm on the ground.
        assert!((back.lat_deg - p.lat_deg).abs() < 1e-9, "{back:?} vs {p:?}");
        assert!((back.lon_deg - p.lon_deg).abs() < 1e-9, "{back:?} vs {p:?}");
        assert!((back.alt_m - p.alt_m).abs() < 1e-4, "{back:?} vs {p:?}");
    }

    #[test]
    fn geographiclib_cartconvert_local_example() {
        // GeographicLib's CartConvert documentation: `CartConvert -l 33 44 20` maps
        // 33.3 44.4 6000 to 37288.97 33374.29 5783.64, printed to 1 cm. The exact up value is
        // 5783.6466 (PyGeodesy's test suite notes 5783.65), so the tolerance is the print step.
        check(
            lla(33.0, 44.0, 20.0),
            lla(33.3, 44.4, 6000.0),
            [37288.97, 33374.29, 5783.64],
            0.01,
        );
    }

    #[test]
    fn geographiclib_geocentric_example() {
        // GeographicLib's CartConvert documentation: 33.3 44.4 6000 maps to the geocentric
        // 3816209.60 3737108.55 3485109.57 (printed to 1 cm).
        let xyz = ecef_from_geodetic(lla(33.3, 44.4, 6000.0)).unwrap();
        let want = [3816209.60, 3737108.55, 3485109.57];
        for i in 0..3 {
            assert!((xyz[i] - want[i]).abs() < 0.006, "{xyz:?}");
        }
    }

    #[test]
    fn wgs84_defining_points() {
        // On the equator the ECEF x is the semi-major axis a = 6378137 m; at the pole z is b.
        let xyz = ecef_from_geodetic(lla(0.0, 0.0, 0.0)).unwrap();
        assert!((xyz[0] - 6_378_137.0).abs() < 1e-6);
        let xyz = ecef_from_geodetic(lla(90.0, 0.0, 0.0)).unwrap();
        assert!((xyz[2] - 6_356_752.314_245).abs() < 1e-3);
        // One arc-second of longitude at the equator is a·π/648000 = 30.922 m of east.
        let d = Datum::new(lla(0.0, 0.0, 0.0)).unwrap();
        let e = d.to_enu(lla(0.0, 1.0 / 3600.0, 0.0)).unwrap();
        assert!((e.east_m - 6_378_137.0 * std::f64::consts::PI / 648_000.0).abs() < 1e-3);
    }

    #[test]
    fn round_trip_within_10_km_is_sub_millimetre() {
        let d = Datum::new(lla(40.1106, -88.2073, 220.0)).unwrap();
        for &(e, n, u) in &[
            (10_000.0, 0.0, 0.0),
            (-7071.0, 7071.0, 15.0),
            (3.2, -9999.0, -3.0),
        ] {
            let p = Enu {
                east_m: e,
                north_m: n,
                up_m: u,
            };
            let g = d.to_geodetic(p).unwrap();
            let q = d.to_enu(g).unwrap();
            let err =
                ((q.east_m - e).powi(2) + (q.north_m - n).powi(2) + (q.up_m - u).powi(2)).sqrt();
            assert!(err < 1e-3, "round-trip error {err} m at {p:?}");
        }
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        assert!(matches!(
            LatLonAlt::new(91.0, 0.0, 0.0),
            Err(GeoError::LatitudeOutOfRange { .. })
        ));
        assert!(matches!(
            LatLonAlt::new(f64::NAN, 0.0, 0.0),
            Err(GeoError::NonFinite { .. })
        ));
        assert!(matches!(
            LatLonAlt::new(0.0, f64::INFINITY, 0.0),
            Err(GeoError::NonFinite { .. })
        ));
        let d = Datum::new(lla(0.0, 0.0, 0.0)).unwrap();
        let bad = Enu {
            east_m: f64::NAN,
            ..Enu::default()
        };
        assert!(matches!(
            d.to_geodetic(bad),
            Err(GeoError::NonFinite { .. })
        ));
        let bad = LatLonAlt {
            lat_deg: -90.5,
            lon_deg: 0.0,
            alt_m: 0.0,
        };
        assert!(d.to_enu(bad).is_err());
    }
}
