//! The AMX entry points off x86_64: never called (`tier()` selects AMX only on x86_64), there
//! so that the dispatch compiles everywhere.

pub unsafe fn configure() {}
pub unsafe fn scores_q64(_: *const u16, _: *const u16, _: usize, _: *mut f32, _: usize) {
    unreachable!("AMX is x86_64 only; tier() never selects it elsewhere")
}
pub unsafe fn product_16x32_with(
    _: *const u16,
    _: usize,
    _: *const u16,
    _: *const u16,
    _: impl FnMut(usize),
) {
    unreachable!("AMX is x86_64 only; tier() never selects it elsewhere")
}
pub unsafe fn product_32x32_with(
    _: *const u16,
    _: usize,
    _: *const u16,
    _: *const u16,
    _: impl FnMut(usize),
) {
    unreachable!("AMX is x86_64 only; tier() never selects it elsewhere")
}
pub unsafe fn store_32x32(_: *mut f32, _: usize) {
    unreachable!("AMX is x86_64 only; tier() never selects it elsewhere")
}
pub unsafe fn block_32x32(
    _: *const u16,
    _: usize,
    _: *const u16,
    _: *const u16,
    _: *mut f32,
    _: usize,
) {
    unreachable!("AMX is x86_64 only; tier() never selects it elsewhere")
}
