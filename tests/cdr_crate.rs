//! tinynav's hand-written CDR (`robot::cdr`, `robot::msgs`) against the `cdr` crate with serde
//! derives (feature `mcap`, for the bag): every message of the bag the independent `rosbags`
//! library wrote decodes to the same fields with both; each side decodes what the other
//! encodes. (Speed: benches/cdr.rs; the choice and its numbers: BENCHMARKS.md.)

#[path = "common/cdr_twins.rs"]
mod twins;

use cdr::{CdrLe, Infinite};
use tinynav::robot::msgs::{self, CameraInfo, CompressedImage, Header, Image, MsgType, Odometry};
use tinynav::robot::replay::Bag;

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/");

#[test]
fn both_decoders_read_the_rosbags_bag_alike() {
    let bag = Bag::open(format!("{FIX}rosbags_small")).unwrap();
    let (messages, skipped) = bag.messages().unwrap();
    assert!(skipped.is_empty(), "{skipped:?}");
    let mut by_type = std::collections::BTreeMap::<String, usize>::new();
    for m in &messages {
        let kind = MsgType::from_schema(&m.schema);
        match kind {
            Some(MsgType::Image) => {
                let ours = Image::decode(&m.data).unwrap();
                let theirs: twins::Image = cdr::deserialize(&m.data).unwrap();
                assert_eq!(twins::image(&ours), theirs, "{}", m.topic);
            }
            Some(MsgType::CameraInfo) => {
                let ours = CameraInfo::decode(&m.data).unwrap();
                let theirs: twins::CameraInfo = cdr::deserialize(&m.data).unwrap();
                assert_eq!(twins::camera_info(&ours), theirs, "{}", m.topic);
            }
            Some(MsgType::Odometry) => {
                let ours = Odometry::decode(&m.data).unwrap();
                let theirs: twins::Odometry = cdr::deserialize(&m.data).unwrap();
                // tinynav reads past the covariances; the rest must agree.
                let mut expect = twins::odometry(&ours);
                expect.pose.covariance = theirs.pose.covariance;
                expect.twist.covariance = theirs.twist.covariance;
                assert_eq!(expect, theirs, "{}", m.topic);
            }
            Some(MsgType::CompressedImage) => {
                let ours = CompressedImage::decode(&m.data).unwrap();
                let theirs: twins::CompressedImage = cdr::deserialize(&m.data).unwrap();
                assert_eq!(ours.data, theirs.data);
                assert_eq!(ours.format, theirs.format);
            }
            _ => continue,
        }
        *by_type.entry(m.schema.clone()).or_default() += 1;
    }
    println!("decoded alike by both: {by_type:?}");
    assert!(by_type.len() >= 3, "{by_type:?}");
}

fn header() -> Header {
    Header {
        stamp: msgs::Time {
            sec: 1_700_000_001,
            nanosec: 250_000_000,
        },
        frame_id: "camera_color_optical_frame".into(),
    }
}

#[test]
fn each_decodes_what_the_other_encodes() {
    let img = Image {
        header: header(),
        height: 7,
        width: 5,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: 11,
        data: (0..77u32).map(|i| (i * 13 % 251) as u8).collect(),
    };
    let ci = CameraInfo {
        header: header(),
        height: 360,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![0.1, -0.2, 0.0, 0.0, 0.01],
        k: [500.0, 0.0, 320.5, 0.0, 501.0, 180.25, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            500.0, 0.0, 320.5, 0.0, 0.0, 501.0, 180.25, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 1,
        binning_y: 1,
        roi: [1, 2, 3, 4],
        roi_do_rectify: true,
    };
    let odom = Odometry {
        header: header(),
        child_frame_id: "base_link".into(),
        position: [1.5, -2.0, 0.0],
        orientation: [0.0, 0.0, 0.3826834, 0.9238795],
        linear: [0.4, 0.0, 0.0],
        angular: [0.0, 0.0, -0.2],
    };
    // Ours → the crate.
    assert_eq!(
        cdr::deserialize::<twins::Image>(&img.encode()).unwrap(),
        twins::image(&img)
    );
    assert_eq!(
        cdr::deserialize::<twins::CameraInfo>(&ci.encode()).unwrap(),
        twins::camera_info(&ci)
    );
    assert_eq!(
        cdr::deserialize::<twins::Odometry>(&odom.encode()).unwrap(),
        twins::odometry(&odom)
    );
    // The crate → ours.
    assert_eq!(Image::decode(&enc(&twins::image(&img))).unwrap(), img);
    assert_eq!(
        CameraInfo::decode(&enc(&twins::camera_info(&ci))).unwrap(),
        ci
    );
    assert_eq!(
        Odometry::decode(&enc(&twins::odometry(&odom))).unwrap(),
        odom
    );
}

/// The crate's CDR (little-endian) of a twin.
fn enc<T: serde::Serialize>(v: &T) -> Vec<u8> {
    cdr::serialize::<_, _, CdrLe>(v, Infinite).unwrap()
}
