//! The process-wide inference backend: ONNX Runtime loaded at run time from
//! `ORT_DYLIB_PATH` (its C API through `libloading`), else, in a build with the `tract`
//! feature, the pure-Rust tract. ONNX Runtime is the default because it is 5 to 8 times
//! faster here and keeps tract's crates (half of a cold build) out of the build;
//! `bash tools/ort.sh` fetches the onnxruntime wheel's library and prints its path, and
//! `tools/run.sh` and `tools/test.sh` set `ORT_DYLIB_PATH` from it.

use super::PolicyError;
use std::path::Path;
use std::sync::OnceLock;

/// The backend in use.
#[derive(Debug, Clone)]
pub struct BackendInfo {
    /// `tract` or `onnxruntime (PATH)`.
    pub name: String,
}

static BACKEND: OnceLock<Result<(BackendInfo, ort::environment::Environment), String>> = OnceLock::new();

/// What to do when no backend is available, in one sentence.
pub const NO_BACKEND: &str = "no ONNX inference backend: set ORT_DYLIB_PATH to an ONNX Runtime library \
     (`bash tools/ort.sh` fetches the onnxruntime wheel's and prints its path), or build with `--features tract`";

/// Sets up the process-wide backend once: ONNX Runtime from `ORT_DYLIB_PATH` when it is
/// set, else tract when it is built in, else an error saying how to get one.
pub fn backend() -> Result<&'static BackendInfo, PolicyError> {
    let r = BACKEND.get_or_init(|| {
        let info = match std::env::var("ORT_DYLIB_PATH") {
            Ok(p) if !p.is_empty() => {
                let api = dylib::load(Path::new(&p))?;
                ort::set_api(api);
                BackendInfo { name: format!("onnxruntime ({p})") }
            }
            _ => fallback()?,
        };
        let env = ort::init().with_name("bge").build().map_err(|e| e.to_string())?;
        Ok((info, env))
    });
    match r {
        Ok((info, _)) => Ok(info),
        Err(e) => Err(PolicyError::BackendSetup(e.clone())),
    }
}

#[cfg(feature = "tract")]
fn fallback() -> Result<BackendInfo, String> {
    ort::set_api(ort_tract::api());
    Ok(BackendInfo { name: "tract".into() })
}

#[cfg(not(feature = "tract"))]
fn fallback() -> Result<BackendInfo, String> {
    Err(NO_BACKEND.into())
}

pub(super) fn environment() -> Result<&'static ort::environment::Environment, PolicyError> {
    backend()?;
    match BACKEND.get() {
        Some(Ok((_, env))) => Ok(env),
        Some(Err(e)) => Err(PolicyError::BackendSetup(e.clone())),
        None => Err(PolicyError::BackendSetup("backend not initialised".into())),
    }
}

#[allow(unsafe_code, reason = "loading a C library and calling its entry point is FFI by nature")]
mod dylib {
    use std::path::Path;

    /// Loads `libonnxruntime.so` and returns its `OrtApi` for the API version ort was built for.
    pub fn load(path: &Path) -> Result<ort::sys::OrtApi, String> {
        // SAFETY: loading ONNX Runtime runs its initialisers, which are sound to run once.
        let lib = unsafe { libloading::Library::new(path) }.map_err(|e| format!("ORT_DYLIB_PATH={}: {e}", path.display()))?;
        // SAFETY: `OrtGetApiBase` has this signature in every ONNX Runtime release.
        let get_base: libloading::Symbol<unsafe extern "C" fn() -> *const ort::sys::OrtApiBase> =
            unsafe { lib.get(b"OrtGetApiBase") }.map_err(|e| format!("{}: not an ONNX Runtime library: {e}", path.display()))?;
        // SAFETY: the base pointer is static data owned by the library, which is never unloaded.
        let api = unsafe {
            let base = get_base();
            if base.is_null() {
                return Err(format!("{}: OrtGetApiBase returned null", path.display()));
            }
            let api = ((*base).GetApi)(ort::sys::ORT_API_VERSION);
            if api.is_null() {
                return Err(format!("{}: this ONNX Runtime does not offer API version {} (too old)", path.display(), ort::sys::ORT_API_VERSION));
            }
            std::ptr::read(api)
        };
        // The API's function pointers live in the library: keep it loaded for the process.
        std::mem::forget(lib);
        Ok(api)
    }
}
