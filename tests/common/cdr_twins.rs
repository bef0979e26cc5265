//! The ROS 2 messages tinynav reads, as serde structs for the `cdr` crate (field order from the
//! `.msg` definitions): the independent decoder tinynav's hand-written CDR is judged against
//! (tests/cdr_crate.rs, benches/cdr.rs).
#![allow(dead_code)]

use serde::{Deserialize, Serialize};

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

/// `float64[36]` as six rows (serde derives arrays up to 32; CDR writes both the same way).
pub type Covariance = [[f64; 6]; 6];

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Covariance,
}

#[derive(Serialize, Deserialize, Debug, PartialEq, Clone)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

/// tinynav's header → the twin.
pub fn header(h: &tinynav::robot::msgs::Header) -> Header {
    Header {
        stamp: Time {
            sec: h.stamp.sec,
            nanosec: h.stamp.nanosec,
        },
        frame_id: h.frame_id.clone(),
    }
}

/// tinynav's image → the twin.
pub fn image(m: &tinynav::robot::msgs::Image) -> Image {
    Image {
        header: header(&m.header),
        height: m.height,
        width: m.width,
        encoding: m.encoding.clone(),
        is_bigendian: m.is_bigendian,
        step: m.step,
        data: m.data.clone(),
    }
}

/// tinynav's camera info → the twin.
pub fn camera_info(m: &tinynav::robot::msgs::CameraInfo) -> CameraInfo {
    CameraInfo {
        header: header(&m.header),
        height: m.height,
        width: m.width,
        distortion_model: m.distortion_model.clone(),
        d: m.d.clone(),
        k: m.k,
        r: m.r,
        p: m.p,
        binning_x: m.binning_x,
        binning_y: m.binning_y,
        roi: RegionOfInterest {
            x_offset: m.roi[0],
            y_offset: m.roi[1],
            height: m.roi[2],
            width: m.roi[3],
            do_rectify: m.roi_do_rectify,
        },
    }
}

/// tinynav's odometry → the twin (covariances zero, as tinynav writes them).
pub fn odometry(m: &tinynav::robot::msgs::Odometry) -> Odometry {
    let v = |a: [f64; 3]| Vector3 {
        x: a[0],
        y: a[1],
        z: a[2],
    };
    Odometry {
        header: header(&m.header),
        child_frame_id: m.child_frame_id.clone(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: v(m.position),
                orientation: Quaternion {
                    x: m.orientation[0],
                    y: m.orientation[1],
                    z: m.orientation[2],
                    w: m.orientation[3],
                },
            },
            covariance: [[0.0; 6]; 6],
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: v(m.linear),
                angular: v(m.angular),
            },
            covariance: [[0.0; 6]; 6],
        },
    }
}
