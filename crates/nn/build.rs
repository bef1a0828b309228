//! Embeds libtorch's library folder as an rpath in this package's test and bench executables, and
//! hands it on as `DEP_FD_NN_LIBTORCH_LIB` so binary crates can do the same in their build.rs
//! (`cargo:rustc-link-arg` from a library's build script only reaches that package's own targets).
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
        println!("cargo:libtorch_lib={lib}");
        // Where device.rs looks for libtorch_cuda.so when a CUDA device is asked for.
        println!("cargo:rustc-env=FD_NN_LIBTORCH_LIB={lib}");
    }
}
