//! The depth a frame comes with, in the units cameras publish: f32 metres, or u16 counts of a
//! scale (the 16UC1 images RealSense, ZED and OAK drivers publish are millimetres).

use crate::error::{Error, Result};

/// One depth image, row-major, the camera's size. A count of 0 is "no reading" (as the drivers
/// write it) and becomes invalid depth, like a NaN in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthImage<'a> {
    /// Metres (invalid: NaN, ±∞, ≤ 0).
    Metres(&'a [f32]),
    /// Millimetres (a 16UC1 image with the usual scale of 0.001 m per count).
    Millimetres(&'a [u16]),
    /// Counts of `metres_per_count` (a 16UC1 topic with another scale).
    Scaled {
        /// The image.
        counts: &'a [u16],
        /// Metres per count (finite, > 0).
        metres_per_count: f32,
    },
}

/// Depth in metres as the u16 millimetres of a 16UC1 image, the inverse of
/// [`DepthImage::Millimetres`]: rounded, saturated at 65.535 m, 0 where there is no reading
/// (NaN, ±∞, ≤ 0).
pub fn to_millimetres(metres: &[f32]) -> impl Iterator<Item = u16> + '_ {
    metres.iter().map(|&z| {
        if z.is_finite() && z > 0.0 {
            (z * 1000.0).round().min(65535.0) as u16
        } else {
            0
        }
    })
}

impl<'a> From<&'a [f32]> for DepthImage<'a> {
    fn from(d: &'a [f32]) -> Self {
        DepthImage::Metres(d)
    }
}

impl<'a> From<&'a Vec<f32>> for DepthImage<'a> {
    fn from(d: &'a Vec<f32>) -> Self {
        DepthImage::Metres(d)
    }
}

impl<'a, const N: usize> From<&'a [f32; N]> for DepthImage<'a> {
    fn from(d: &'a [f32; N]) -> Self {
        DepthImage::Metres(d)
    }
}

impl DepthImage<'_> {
    /// Pixels in the image.
    pub fn len(&self) -> usize {
        match self {
            DepthImage::Metres(d) => d.len(),
            DepthImage::Millimetres(c) | DepthImage::Scaled { counts: c, .. } => c.len(),
        }
    }

    /// True for an image with no pixels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The image in metres: borrowed as it is, or converted into `scratch` (reused across frames,
    /// so a steady loop does not allocate).
    pub fn metres<'s>(&'s self, scratch: &'s mut Vec<f32>) -> Result<&'s [f32]> {
        let (counts, scale) = match *self {
            DepthImage::Metres(d) => return Ok(d),
            DepthImage::Millimetres(c) => {
                // Divided, not multiplied by 0.001: the nearest f32 to each millimetre value.
                scratch.clear();
                scratch.extend(
                    c.iter()
                        .map(|&c| if c == 0 { f32::NAN } else { c as f32 / 1000.0 }),
                );
                return Ok(scratch);
            }
            DepthImage::Scaled {
                counts,
                metres_per_count,
            } => (counts, metres_per_count),
        };
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::InvalidInput {
                what: "depth scale",
                reason: format!("metres per count must be finite and > 0, got {scale}"),
            });
        }
        scratch.clear();
        scratch.extend(counts.iter().map(|&c| {
            if c == 0 {
                f32::NAN
            } else {
                (c as f64 * scale as f64) as f32
            }
        }));
        Ok(scratch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metres_round_trip_through_millimetres() {
        let m = [1.2344f32, 0.0, f32::NAN, -1.0, 70.0, 0.0004, 3.0];
        let mm: Vec<u16> = to_millimetres(&m).collect();
        assert_eq!(mm, [1234, 0, 0, 0, 65535, 0, 3000]);
        let mut scratch = Vec::new();
        let img = DepthImage::Millimetres(&mm);
        let back = img.metres(&mut scratch).unwrap();
        assert!((back[0] - 1.234).abs() < 1e-6 && back[1].is_nan() && back[6] == 3.0);
    }

    #[test]
    fn counts_convert_and_zero_is_no_reading() {
        let mut s = Vec::new();
        let mm = [0u16, 1, 1500, u16::MAX];
        let m = DepthImage::Millimetres(&mm)
            .metres(&mut s)
            .unwrap()
            .to_vec();
        assert!(m[0].is_nan());
        assert_eq!(&m[1..], &[0.001, 1.5, 65.535]);
        let sc = DepthImage::Scaled {
            counts: &mm,
            metres_per_count: 0.0001,
        };
        assert!((sc.metres(&mut s).unwrap()[2] - 0.15).abs() < 1e-7);
        let bad = DepthImage::Scaled {
            counts: &mm,
            metres_per_count: f32::NAN,
        };
        assert!(matches!(
            bad.metres(&mut s),
            Err(Error::InvalidInput { .. })
        ));
        let f = [1.0f32, 2.0];
        let d: DepthImage<'_> = (&f).into();
        assert_eq!(d.metres(&mut s).unwrap(), &f);
        assert_eq!(d.len(), 2);
    }
}
