//! The `fusiondepth` command-line tool.
fn main() {
    println!("fusiondepth: work in progress");
}
