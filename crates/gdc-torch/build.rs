//! Embeds libtorch's library folder (handed on by fd-nn) as an rpath in this package's test and
//! bench executables, so they run without LD_LIBRARY_PATH.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_FD_NN_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_FD_NN_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
