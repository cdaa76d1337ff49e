//! A file mapped shared into this process: how loop processes share a fault ledger or the
//! lockstep doorbells outside iceoryx2. A leaf: it imports nothing of the runtime.

use std::io;

/// Maps the first `len` bytes of `file` (at least that long) shared, read-write.
pub fn map(file: &std::fs::File, len: usize) -> io::Result<*mut u8> {
    use std::os::unix::io::AsRawFd;
    // SAFETY: a fresh shared mapping of an open file, checked for failure.
    let base = unsafe {
        libc::mmap(
            core::ptr::null_mut(),
            len,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            file.as_raw_fd(),
            0,
        )
    };
    if base == libc::MAP_FAILED {
        return Err(io::Error::last_os_error());
    }
    Ok(base as *mut u8)
}

/// Creates (truncating) `path` of `len` bytes, maps it and touches every page, so that
/// writing into it later never faults a page in (a release must not).
pub fn create_touched(path: &std::path::Path, len: usize) -> io::Result<*mut u8> {
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(path)?;
    file.set_len(len as u64)?;
    let base = map(&file, len)?;
    let mut off = 0;
    while off < len {
        // SAFETY: inside the `len` bytes just mapped.
        unsafe { base.add(off).write_volatile(0) };
        off += 4096;
    }
    Ok(base)
}

/// Unmaps what `map` mapped.
///
/// # Safety
/// `base` and `len` are those of one `map`, and nothing uses the mapping afterwards.
pub unsafe fn unmap(base: *mut u8, len: usize) {
    // SAFETY: by the caller's contract.
    unsafe {
        libc::munmap(base as *mut libc::c_void, len);
    }
}
