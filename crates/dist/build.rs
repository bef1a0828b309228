//! Compiles the C++ shim over c10d (`src/shim.cpp`) against the headers of the libtorch that
//! tch links, and embeds libtorch's library folder as an rpath in this package's tests.
//!
//! `ProcessGroupGloo.hpp` includes gloo's own headers, which the torch wheel does not ship; gloo's
//! code is inside `libtorch_cpu.so`, so only the headers are needed (Debian: `libgloo-dev`,
//! which the project's setup installs).
use std::path::{Path, PathBuf};

fn main() {
    println!("cargo:rerun-if-changed=src/shim.cpp");
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    println!("cargo:rerun-if-env-changed=GLOO_INCLUDE_DIR");
    let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        panic!("fd-dist: torch-sys did not say where libtorch is (DEP_TCH_LIBTORCH_LIB unset)");
    };
    let lib = PathBuf::from(lib);
    let root = lib.parent().unwrap_or(Path::new("/"));
    let include = root.join("include");
    let gloo_include = std::env::var("GLOO_INCLUDE_DIR").unwrap_or_else(|_| "/usr/include".into());
    if !Path::new(&gloo_include).join("gloo/context.h").exists() {
        panic!(
            "fd-dist: gloo's headers are missing ({gloo_include}/gloo/context.h not found). \
             Install them with `apt-get install libgloo-dev` (scripts/setup-torch.sh does), \
             or set GLOO_INCLUDE_DIR to the folder that holds gloo/"
        );
    }
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    cc::Build::new()
        .cpp(true)
        .file("src/shim.cpp")
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .include(&gloo_include)
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .flag("-DUSE_C10D_GLOO")
        .flag_if_supported("-Wno-unused-parameter")
        .flag_if_supported("-Wno-deprecated-declarations")
        .warnings(false)
        .compile("fd_dist_shim");
    println!("cargo:rustc-link-search=native={}", lib.display());
    println!("cargo:rustc-link-lib=dylib=torch_cpu");
    println!("cargo:rustc-link-lib=dylib=c10");
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
}
