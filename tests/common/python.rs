//! The tests' own Python: a virtual environment with every client of tests/requirements.txt
//! (pymavlink, MAVSDK, mcap), made the first time a test asks for it and kept under the
//! target directory, so that `cargo test --workspace` needs nothing installed by hand.
//!
//! The environment's folder is named by a digest of the requirements file: a changed pin
//! makes a new one. Test binaries run one after the other, but a user may run several at
//! once, so making it holds an exclusive lock on a file beside it (`flock`), and a stamp
//! written last says it is complete: a binary that finds the stamp uses it, one that finds
//! a half-made folder (a killed install) makes it again.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const REQUIREMENTS: &str = include_str!("../requirements.txt");

/// FNV-1a of the requirements: the environment's name.
fn digest(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The environment's interpreter (made on the first call of the process).
pub fn python() -> &'static Path {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        let dir = tmp.join(format!("pyenv-{:016x}", digest(REQUIREMENTS)));
        std::fs::create_dir_all(&tmp).expect("the target directory's tmp/");
        let _lock = Lock::take(&tmp.join("pyenv.lock"));
        let stamp = dir.join("flightloop-complete");
        if !stamp.exists() {
            make(&dir);
            std::fs::write(&stamp, REQUIREMENTS).expect("the environment's stamp");
        }
        dir.join("bin/python")
    })
}

/// Makes the environment at `dir` from scratch, or panics with what to do instead.
fn make(dir: &Path) {
    let _ = std::fs::remove_dir_all(dir);
    // The pins as this binary was built with them, written beside the environment: a test
    // of another crate (examples/custom-loop includes this file) finds them there too.
    let requirements = dir.with_extension("requirements.txt");
    std::fs::write(&requirements, REQUIREMENTS).expect("the requirements beside the environment");
    let requirements = requirements.display();
    let by_hand = format!(
        "to make it by hand: python3 -m venv {d} && {d}/bin/python -m pip install -r \
         {requirements} && touch {d}/flightloop-complete",
        d = dir.display()
    );
    let venv = Command::new("python3")
        .args(["-m", "venv"])
        .arg(dir)
        .output()
        .unwrap_or_else(|e| {
            panic!("the tests need python3 (with venv; tested with 3.11) on PATH: {e}")
        });
    assert!(
        venv.status.success(),
        "python3 -m venv {} failed (on Debian: apt-get install python3-venv): {}",
        dir.display(),
        String::from_utf8_lossy(&venv.stderr)
    );
    eprintln!(
        "installing the tests' Python clients (tests/requirements.txt) into {}",
        dir.display()
    );
    let pip = Command::new(dir.join("bin/python"))
        .args(["-m", "pip", "install", "--disable-pip-version-check", "-q"])
        .args(["--no-input", "-r"])
        .arg(dir.with_extension("requirements.txt"))
        .output()
        .expect("the environment's python");
    assert!(
        pip.status.success(),
        "cannot install the tests' Python clients from PyPI (is the registry reachable?); \
         {by_hand}\n{}",
        String::from_utf8_lossy(&pip.stderr)
    );
}

/// An exclusive `flock` on a file, released when dropped (or when the process dies).
struct Lock(std::fs::File);

impl Lock {
    fn take(path: &Path) -> Lock {
        use std::os::fd::AsRawFd;
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        // SAFETY: a valid descriptor, owned by `f` for the lock's life.
        let rc = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) };
        assert_eq!(rc, 0, "flock {}", path.display());
        Lock(f)
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        use std::os::fd::AsRawFd;
        // SAFETY: the descriptor is still open.
        unsafe { libc::flock(self.0.as_raw_fd(), libc::LOCK_UN) };
    }
}
