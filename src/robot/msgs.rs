//! The ROS 2 messages tinynav reads from (and, for tests and tools, writes to) bags:
//! `sensor_msgs/msg/{Image, CompressedImage, CameraInfo}` and `nav_msgs/msg/Odometry`, in CDR
//! ([`super::cdr`]), with their conversions to what [`crate::Navigator::plan_with_odometry`]
//! takes. Field order follows the `.msg` definitions ([`schema_text`] has them for writers).

use glam::Vec2;

use super::cdr::{Reader, Writer};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use crate::navigator::Pose2;

fn bad(what: &str, reason: impl Into<String>) -> Error {
    Error::Bag {
        what: what.into(),
        reason: reason.into(),
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds (< 10⁹).
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch.
    pub fn as_nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// From nanoseconds since the epoch.
    pub fn from_nanos(ns: i64) -> Self {
        Self {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame.
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut Reader<'_>) -> Result<Self> {
        let sec = r.i32()?;
        let nanosec = r.u32()?;
        Ok(Self {
            stamp: Time { sec, nanosec },
            frame_id: r.string()?,
        })
    }

    fn write(&self, w: &mut Writer) {
        w.i32(self.stamp.sec)
            .u32(self.stamp.nanosec)
            .string(&self.frame_id);
    }
}

/// `sensor_msgs/msg/Image`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Image {
    /// Stamp and camera frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `16UC1`, …).
    pub encoding: String,
    /// 1 when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row (≥ width × bytes per pixel; rows may be padded).
    pub step: u32,
    /// Pixels.
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CompressedImage {
    /// Stamp and camera frame.
    pub header: Header,
    /// `jpeg` or `png` (image_transport may add details after the codec: `rgb8; jpeg compressed bgr8`).
    pub format: String,
    /// The compressed bytes.
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/CameraInfo` (the fields tinynav uses plus what precedes them).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraInfo {
    /// Stamp and camera frame.
    pub header: Header,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, …
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major: `[fx 0 cx; 0 fy cy; 0 0 1]`.
    pub k: [f64; 9],
    /// Rectification rotation.
    pub r: [f64; 9],
    /// Projection matrix (3 × 4).
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1 = none).
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Region of interest: x_offset, y_offset, height, width.
    pub roi: [u32; 4],
    /// Region of interest: do_rectify.
    pub roi_do_rectify: bool,
}

/// `nav_msgs/msg/Odometry` (covariances are read past, written as zeros).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Odometry {
    /// Stamp and the odometry frame (`odom`).
    pub header: Header,
    /// The robot frame (`base_link`).
    pub child_frame_id: String,
    /// Position in the odometry frame (m).
    pub position: [f64; 3],
    /// Orientation quaternion (x, y, z, w).
    pub orientation: [f64; 4],
    /// Linear velocity in the child frame (m/s).
    pub linear: [f64; 3],
    /// Angular velocity in the child frame (rad/s).
    pub angular: [f64; 3],
}

impl Image {
    /// Decodes CDR.
    pub fn decode(buf: &[u8]) -> Result<Self> {
        let mut r = Reader::new(buf)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            height: r.u32()?,
            width: r.u32()?,
            encoding: r.string()?,
            is_bigendian: r.u8()?,
            step: r.u32()?,
            data: r.bytes()?.to_vec(),
        })
    }

    /// Encodes CDR.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.u32(self.height)
            .u32(self.width)
            .string(&self.encoding)
            .u8(self.is_bigendian)
            .u32(self.step)
            .bytes(&self.data);
        w.finish()
    }

    /// Checks the size against [`crate::frames::MAX_SIDE`] and `step`/`data` against the
    /// encoding's bytes per pixel; returns the rows as slices of `width × bpp` bytes.
    fn rows(&self, bpp: usize) -> Result<impl Iterator<Item = &[u8]>> {
        let (w, h) = (self.width as usize, self.height as usize);
        let max = crate::frames::MAX_SIDE as usize;
        if w == 0 || h == 0 || w > max || h > max {
            return Err(bad(
                "image",
                format!("{w}×{h} is empty or larger than {max} per side"),
            ));
        }
        let row = w * bpp;
        let step = self.step as usize;
        if step < row || self.data.len() < step * (h - 1) + row {
            return Err(bad(
                "image",
                format!(
                    "{}: step {step} and {} data bytes do not hold {w}×{h} pixels of {bpp} bytes",
                    self.encoding,
                    self.data.len()
                ),
            ));
        }
        Ok((0..h).map(move |y| &self.data[y * step..y * step + row]))
    }

    /// `H × W × 3` RGB from `rgb8`, `bgr8`, `rgba8` or `bgra8`.
    pub fn to_rgb(&self) -> Result<Vec<u8>> {
        let (bpp, order): (usize, [usize; 3]) = match self.encoding.as_str() {
            "rgb8" => (3, [0, 1, 2]),
            "bgr8" | "8UC3" => (3, [2, 1, 0]),
            "rgba8" => (4, [0, 1, 2]),
            "bgra8" => (4, [2, 1, 0]),
            e => {
                return Err(bad(
                    "image",
                    format!("colour encoding {e:?}: rgb8, bgr8, rgba8 or bgra8 are read"),
                ));
            }
        };
        // Sizes are checked (rows) before anything is allocated for them.
        let rows = self.rows(bpp)?;
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize * 3);
        for row in rows {
            for px in row.chunks_exact(bpp) {
                out.extend_from_slice(&[px[order[0]], px[order[1]], px[order[2]]]);
            }
        }
        Ok(out)
    }

    /// `H × W` depth in metres from `16UC1`/`mono16` (millimetres; 0 = no reading stays 0, which
    /// the occupancy stage treats as invalid) or `32FC1` (metres; NaN/∞ kept as invalid).
    pub fn to_depth_m(&self) -> Result<Vec<f32>> {
        let big = self.is_bigendian != 0;
        let bpp = match self.encoding.as_str() {
            "16UC1" | "mono16" => 2,
            "32FC1" => 4,
            e => {
                return Err(bad(
                    "depth image",
                    format!("encoding {e:?}: 16UC1 (mm) or 32FC1 (m) are read"),
                ));
            }
        };
        // Sizes are checked (rows) before anything is allocated for them.
        let rows = self.rows(bpp)?;
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        match bpp {
            2 => {
                for row in rows {
                    out.extend(row.chunks_exact(2).map(|b| {
                        let v = if big {
                            u16::from_be_bytes([b[0], b[1]])
                        } else {
                            u16::from_le_bytes([b[0], b[1]])
                        };
                        v as f32 * 1e-3
                    }));
                }
            }
            _ => {
                for row in rows {
                    out.extend(row.chunks_exact(4).map(|b| {
                        let b = [b[0], b[1], b[2], b[3]];
                        if big {
                            f32::from_be_bytes(b)
                        } else {
                            f32::from_le_bytes(b)
                        }
                    }));
                }
            }
        }
        Ok(out)
    }
}

impl CompressedImage {
    /// Decodes CDR.
    pub fn decode(buf: &[u8]) -> Result<Self> {
        let mut r = Reader::new(buf)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            format: r.string()?,
            data: r.bytes()?.to_vec(),
        })
    }

    /// Encodes CDR.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.string(&self.format).bytes(&self.data);
        w.finish()
    }

    /// RGB pixels and size (JPEG or PNG, decoded with [`crate::frames::decode_rgb`]'s limits).
    pub fn to_rgb(&self) -> Result<(Vec<u8>, u32, u32)> {
        crate::frames::decode_rgb(&self.data)
    }
}

impl CameraInfo {
    /// Decodes CDR.
    pub fn decode(buf: &[u8]) -> Result<Self> {
        let mut r = Reader::new(buf)?;
        let header = Header::read(&mut r)?;
        let height = r.u32()?;
        let width = r.u32()?;
        let distortion_model = r.string()?;
        let d = r.f64_seq()?;
        let k = r.f64_array::<9>()?;
        let rr = r.f64_array::<9>()?;
        let p = r.f64_array::<12>()?;
        let binning_x = r.u32()?;
        let binning_y = r.u32()?;
        let roi = [r.u32()?, r.u32()?, r.u32()?, r.u32()?];
        let roi_do_rectify = r.u8()? != 0;
        Ok(Self {
            header,
            height,
            width,
            distortion_model,
            d,
            k,
            r: rr,
            p,
            binning_x,
            binning_y,
            roi,
            roi_do_rectify,
        })
    }

    /// Encodes CDR.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.u32(self.height)
            .u32(self.width)
            .string(&self.distortion_model)
            .f64_seq(&self.d)
            .f64s(&self.k)
            .f64s(&self.r)
            .f64s(&self.p)
            .u32(self.binning_x)
            .u32(self.binning_y);
        for v in self.roi {
            w.u32(v);
        }
        w.u8(self.roi_do_rectify as u8);
        w.finish()
    }

    /// A pinhole camera from `K` (binning divides the focal lengths and the principal point).
    /// Distortion is not modelled: feed rectified images (`image_rect`), see docs/ROBOT.md.
    pub fn intrinsics(&self) -> Result<Intrinsics> {
        let bx = self.binning_x.max(1) as f64;
        let by = self.binning_y.max(1) as f64;
        let i = Intrinsics {
            width: (self.width as f64 / bx) as u32,
            height: (self.height as f64 / by) as u32,
            fx: (self.k[0] / bx) as f32,
            fy: (self.k[4] / by) as f32,
            cx: (self.k[2] / bx) as f32,
            cy: (self.k[5] / by) as f32,
        };
        let ok = [i.fx, i.fy, i.cx, i.cy].iter().all(|v| v.is_finite())
            && i.fx > 0.0
            && i.fy > 0.0
            && i.width > 0
            && i.height > 0;
        if !ok {
            return Err(bad(
                "camera_info",
                format!(
                    "K = {:?} with {}×{} is not a pinhole camera (fx, fy > 0, finite)",
                    self.k, self.width, self.height
                ),
            ));
        }
        Ok(i)
    }

    /// True when any distortion coefficient is non-zero (the images are not rectified).
    pub fn is_distorted(&self) -> bool {
        self.d.iter().any(|&c| c != 0.0)
    }
}

impl Odometry {
    /// Decodes CDR.
    pub fn decode(buf: &[u8]) -> Result<Self> {
        let mut r = Reader::new(buf)?;
        let header = Header::read(&mut r)?;
        let child_frame_id = r.string()?;
        let p = r.f64_array::<7>()?;
        r.skip_f64s(36)?; // pose covariance
        let t = r.f64_array::<6>()?;
        r.skip_f64s(36)?; // twist covariance
        Ok(Self {
            header,
            child_frame_id,
            position: [p[0], p[1], p[2]],
            orientation: [p[3], p[4], p[5], p[6]],
            linear: [t[0], t[1], t[2]],
            angular: [t[3], t[4], t[5]],
        })
    }

    /// Encodes CDR (covariances zero).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.string(&self.child_frame_id)
            .f64s(&self.position)
            .f64s(&self.orientation)
            .f64s(&[0.0; 36])
            .f64s(&self.linear)
            .f64s(&self.angular)
            .f64s(&[0.0; 36]);
        w.finish()
    }

    /// The planar pose (x, y, yaw about z) in the odometry frame.
    pub fn pose2(&self) -> Pose2 {
        let [x, y, z, w] = self.orientation;
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        Pose2 {
            x: self.position[0] as f32,
            y: self.position[1] as f32,
            yaw: yaw as f32,
        }
    }

    /// The last command as tinynav takes it: (forward speed, yaw rate).
    pub fn velocity(&self) -> [f32; 2] {
        [self.linear[0] as f32, self.angular[2] as f32]
    }

    /// An odometry message for a planar pose and velocity (tests, tools).
    pub fn planar(stamp: Time, pose: Pose2, velocity: [f32; 2]) -> Self {
        let (s, c) = (pose.yaw as f64 / 2.0).sin_cos();
        Self {
            header: Header {
                stamp,
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            position: [pose.x as f64, pose.y as f64, 0.0],
            orientation: [0.0, 0.0, s, c],
            linear: [velocity[0] as f64, 0.0, 0.0],
            angular: [0.0, 0.0, velocity[1] as f64],
        }
    }
}

/// The ROS 2 message types tinynav reads, by schema name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MsgType {
    /// `sensor_msgs/msg/Image`.
    Image,
    /// `sensor_msgs/msg/CompressedImage`.
    CompressedImage,
    /// `sensor_msgs/msg/CameraInfo`.
    CameraInfo,
    /// `nav_msgs/msg/Odometry`.
    Odometry,
}

impl MsgType {
    /// From an MCAP schema name (`sensor_msgs/msg/Image`; ROS 1 style `sensor_msgs/Image` too).
    pub fn from_schema(name: &str) -> Option<Self> {
        Some(match name.replace("/msg/", "/").as_str() {
            "sensor_msgs/Image" => Self::Image,
            "sensor_msgs/CompressedImage" => Self::CompressedImage,
            "sensor_msgs/CameraInfo" => Self::CameraInfo,
            "nav_msgs/Odometry" => Self::Odometry,
            _ => return None,
        })
    }

    /// The ROS 2 schema name.
    pub fn schema_name(self) -> &'static str {
        match self {
            Self::Image => "sensor_msgs/msg/Image",
            Self::CompressedImage => "sensor_msgs/msg/CompressedImage",
            Self::CameraInfo => "sensor_msgs/msg/CameraInfo",
            Self::Odometry => "nav_msgs/msg/Odometry",
        }
    }
}

/// `ros2msg` schema text (the message definition with its dependencies, as rosbag2 stores it)
/// for writers of bags.
pub fn schema_text(t: MsgType) -> String {
    const SEP: &str =
        "\n================================================================================\n";
    let header = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id";
    let time = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec";
    match t {
        MsgType::Image => format!(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data{SEP}{header}{SEP}{time}"
        ),
        MsgType::CompressedImage => {
            format!("std_msgs/Header header\nstring format\nuint8[] data{SEP}{header}{SEP}{time}")
        }
        MsgType::CameraInfo => format!(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi{SEP}{header}{SEP}{time}{SEP}MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify"
        ),
        MsgType::Odometry => format!(
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist{SEP}{header}{SEP}{time}{SEP}MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance{SEP}MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation{SEP}MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z{SEP}MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w{SEP}MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance{SEP}MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular{SEP}MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z"
        ),
    }
}

/// The robot-frame goal of a frame: `goal` is in the odometry frame when the pose is known
/// (a fixed point the robot drives to), else already in the robot frame.
pub fn goal_in_robot_frame(goal: Vec2, pose: Option<Pose2>) -> Vec2 {
    match pose {
        Some(p) => p.to_robot(goal),
        None => goal,
    }
}
