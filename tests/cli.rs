//! The `tinynav` binary: stand-in weights → encode (CPU backend) → a safetensors of patch tokens;
//! bad arguments exit non-zero with a message.

use std::process::Command;

#[test]
fn standin_then_encode_writes_tokens() {
    let dir = std::env::temp_dir().join(format!("tinynav-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = dir.join("w.safetensors");
    let img = dir.join("i.png");
    let out = dir.join("f.safetensors");
    image::RgbImage::from_fn(90, 50, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 5) as u8, 77])
    })
    .save(&img)
    .unwrap();
    let bin = env!("CARGO_BIN_EXE_tinynav");
    let st = Command::new(bin)
        .args(["standin", "--out"])
        .arg(&w)
        .args(["--dtype", "f16"])
        .status()
        .unwrap();
    assert!(st.success());
    let st = Command::new(bin)
        .args(["encode", "--backend", "cpu", "--size", "56x28", "--weights"])
        .arg(&w)
        .arg("--image")
        .arg(&img)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let bytes = std::fs::read(&out).unwrap();
    let t = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(t.tensor("tokens").unwrap().shape(), &[2, 4, 384]);
    let bad = Command::new(bin)
        .args(["encode", "--backend", "cpu", "--size", "50x28", "--weights"])
        .arg(&w)
        .arg("--image")
        .arg(&img)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("multiple of 14"));
    let _ = std::fs::remove_dir_all(&dir);
}
