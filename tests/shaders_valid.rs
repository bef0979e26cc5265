//! Every WGSL shader (with its generated prelude) parses and validates with naga — no GPU needed,
//! so a shader typo fails here with a readable message even on machines without an adapter.

use tinynav::gpu::Shader;

fn all() -> Vec<Shader> {
    use tinynav::{diffusion, encoder, geometry, heads, navigator, nn};
    vec![
        geometry::camera::SHADER,
        geometry::depth_filter::SHADER,
        geometry::occupancy::SHADER,
        geometry::edt::SHADER,
        geometry::costmap::SHADER,
        geometry::bspline::SHADER,
        geometry::critic::SHADER,
        geometry::refine::SHADER,
        nn::matmul::SHADER,
        nn::matmul::SHADER_F16,
        nn::layernorm::SHADER,
        nn::conv2d::SHADER,
        nn::softmax::SHADER,
        encoder::preprocess::SHADER,
        encoder::gpu::SHADER,
        diffusion::ddpm::SHADER,
        heads::gpu::SHADER,
        navigator::SHADER,
        navigator::sides::SHADER,
    ]
}

#[test]
fn every_shader_validates() {
    let shaders = all();
    // Preludes (shared helpers) are not shaders of their own; matmul.wgsl is listed twice
    // (f32 and f16 variants).
    let preludes = ["common.wgsl", "finite.wgsl", "gelu.wgsl", "ground.wgsl"];
    let files = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".wgsl") && !preludes.contains(&n.as_str()))
        .count();
    assert_eq!(shaders.len(), files + 1, "a shader file is not listed here");
    for s in shaders {
        let src = s.full_source();
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{}: {}", s.name, e.emit_to_string(&src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::all(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {e:?}", s.name));
    }
}
