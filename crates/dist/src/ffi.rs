//! The shim's C interface (`src/shim.cpp`). Tensors cross as tch's `at::Tensor*`.

use std::ffi::{c_char, c_int, c_void};

/// The shim's process group (store + gloo backend).
#[repr(C)]
pub(crate) struct RawGroup {
    _private: [u8; 0],
}

extern "C" {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn fd_dist_new_gloo(
        host: *const c_char,
        port: u16,
        rank: c_int,
        world_size: c_int,
        is_server: c_int,
        prefix: *const c_char,
        interfaces: *const c_char,
        timeout_ms: i64,
        err: *mut *mut c_char,
    ) -> *mut RawGroup;
    pub(crate) fn fd_dist_free(group: *mut RawGroup);
    pub(crate) fn fd_dist_free_error(err: *mut c_char);
    pub(crate) fn fd_dist_all_reduce(
        group: *mut RawGroup,
        tensor: *mut c_void,
        op: c_int,
        err: *mut *mut c_char,
    ) -> c_int;
    pub(crate) fn fd_dist_broadcast(
        group: *mut RawGroup,
        tensor: *mut c_void,
        root: c_int,
        err: *mut *mut c_char,
    ) -> c_int;
    pub(crate) fn fd_dist_all_gather(
        group: *mut RawGroup,
        input: *mut c_void,
        output: *mut c_void,
        err: *mut *mut c_char,
    ) -> c_int;
    pub(crate) fn fd_dist_barrier(group: *mut RawGroup, err: *mut *mut c_char) -> c_int;
    pub(crate) fn fd_dist_missing_peers(
        group: *mut RawGroup,
        rank: c_int,
        world_size: c_int,
        wait_ms: i64,
        missing: *mut u8,
        err: *mut *mut c_char,
    ) -> c_int;
}

/// Takes ownership of a shim error message.
///
/// # Safety
/// `err` is null or a message the shim allocated and nobody freed yet.
pub(crate) unsafe fn take_error(err: *mut c_char) -> String {
    if err.is_null() {
        return "no message".to_owned();
    }
    let text = std::ffi::CStr::from_ptr(err).to_string_lossy().into_owned();
    fd_dist_free_error(err);
    text
}
