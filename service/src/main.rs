//! The `sideslip` command: the service and its offline tools.

fn main() {
    println!("sideslip {}", env!("CARGO_PKG_VERSION"));
}
