//! The crate's one error type. Every fallible public function returns [`Result`].

use thiserror::Error;

/// Everything that can go wrong in tinynav, as a typed value (never a panic on user data).
#[derive(Debug, Error)]
pub enum Error {
    /// No GPU adapter matched (or none exists). `tried` lists what was enumerated.
    #[error(
        "no GPU adapter found (backends {backends}, name filter {filter:?}); adapters seen: [{tried}]"
    )]
    NoAdapter {
        /// Backends that were searched.
        backends: String,
        /// The `WGPU_ADAPTER_NAME` filter, if any.
        filter: Option<String>,
        /// Adapters that were enumerated but rejected.
        tried: String,
    },
    /// The adapter refused the device request (features/limits).
    #[error("device request failed: {0}")]
    RequestDevice(String),
    /// The adapter lacks a limit this workload needs.
    #[error("adapter limit {limit} is {have}, need {need}")]
    Limit {
        /// Name of the wgpu limit.
        limit: &'static str,
        /// What the adapter offers.
        have: u64,
        /// What the workload needs.
        need: u64,
    },
    /// A wgpu validation error caught by an error scope.
    #[error("GPU validation error in {context}: {message}")]
    Validation {
        /// What was being done.
        context: String,
        /// wgpu's message.
        message: String,
    },
    /// The GPU ran out of memory.
    #[error("GPU out of memory in {0}")]
    OutOfMemory(String),
    /// The device was lost (driver reset, destroyed).
    #[error("GPU device lost: {0}")]
    DeviceLost(String),
    /// Mapping a buffer for read-back failed, or waiting for the GPU failed.
    #[error("GPU read-back failed: {0}")]
    Readback(String),
    /// A buffer pool request that cannot be satisfied.
    #[error("buffer pool: {0}")]
    Pool(String),
    /// A configuration value is out of its valid range.
    #[error("invalid config: {field}: {reason}")]
    InvalidConfig {
        /// Which field.
        field: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// An input has the wrong shape.
    #[error("shape mismatch for {what}: expected {expected}, got {got}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Expected shape, human readable.
        expected: String,
        /// Actual shape.
        got: String,
    },
    /// An input value is unusable (e.g. non-finite goal).
    #[error("invalid input {what}: {reason}")]
    InvalidInput {
        /// Which input.
        what: &'static str,
        /// Why.
        reason: String,
    },
    /// A weights file that cannot be parsed (truncated, not safetensors, unknown layout).
    #[error("weights {what}: {reason}")]
    Weights {
        /// File or part concerned.
        what: String,
        /// Why.
        reason: String,
    },
    /// A tensor the model needs is not in the weights file.
    #[error("weights: missing tensor {name}")]
    MissingTensor {
        /// Tensor name (in the file's layout).
        name: String,
    },
    /// A tensor has the wrong shape.
    #[error("weights: tensor {name} has shape {got:?}, expected {expected:?}")]
    TensorShape {
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// Shape in the file.
        got: Vec<usize>,
    },
    /// A tensor has a dtype the loader does not convert (f32, f16, bf16 are accepted).
    #[error("weights: tensor {name} has dtype {dtype}, expected f32, f16 or bf16")]
    TensorDtype {
        /// Tensor name.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// File I/O.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A bag, a ROS message or a recording that cannot be read or written.
    #[error("{what}: {reason}")]
    Bag {
        /// File, topic or message concerned.
        what: String,
        /// Why.
        reason: String,
    },
    /// Image decoding/encoding.
    #[error("image error: {0}")]
    Image(#[from] image::ImageError),
}

/// Result with [`enum@Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::InvalidConfig`].
    pub fn config(field: &'static str, reason: impl Into<String>) -> Self {
        Error::InvalidConfig {
            field,
            reason: reason.into(),
        }
    }
}

/// Opens `path` for reading if it is a regular file (symlinks followed). Checked with `stat`
/// before `open`: opening a FIFO blocks until a writer appears, so `--weights /dev/stdin`-like
/// mistakes would hang instead of failing; directories, sockets and devices are refused too.
pub(crate) fn open_regular(path: &std::path::Path) -> Result<std::fs::File> {
    let io = |source| Error::Io {
        path: path.display().to_string(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        let kind = if meta.is_dir() {
            "a directory"
        } else {
            "a FIFO, socket or device"
        };
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("not a regular file ({kind})"),
        )));
    }
    std::fs::File::open(path).map_err(io)
}

/// The bytes of `path` if it is a regular file ([`open_regular`]).
pub(crate) fn read_regular(path: &std::path::Path) -> Result<Vec<u8>> {
    use std::io::Read;
    let mut f = open_regular(path)?;
    let mut out = Vec::new();
    f.read_to_end(&mut out).map_err(|source| Error::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(out)
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;

    #[test]
    fn a_fifo_or_directory_is_refused_without_blocking() {
        let dir = std::env::temp_dir().join(format!("tinynav-fifo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("weights.safetensors");
        let _ = std::fs::remove_file(&fifo);
        let ok = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .expect("mkfifo runs")
            .success();
        assert!(ok, "mkfifo made the FIFO");
        // Would block forever on open() without the stat check (no writer ever comes).
        let e = read_regular(&fifo).unwrap_err().to_string();
        assert!(e.contains("not a regular file (a FIFO"), "{e}");
        let e = open_regular(&dir).unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
        let file = dir.join("f.bin");
        std::fs::write(&file, [1u8, 2, 3]).unwrap();
        assert_eq!(read_regular(&file).unwrap(), vec![1, 2, 3]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
