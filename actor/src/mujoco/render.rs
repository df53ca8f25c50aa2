//! Offscreen rendering with MuJoCo's own renderer (`mjr_*`) in a headless
//! OpenGL context made through EGL: a GPU's EGL where the driver offers a
//! device, else Mesa's software renderer (llvmpipe) on the surfaceless platform,
//! so it works on a machine without a display or a GPU.
//!
//! libEGL is opened at run time (`dlopen`, global scope) rather than linked:
//! MuJoCo finds OpenGL's functions through the `eglGetProcAddress` of the
//! process, and a build or a machine without EGL still runs everything but
//! rendering, which then fails with a clear error.

use std::ffi::{c_char, c_void, CStr, CString};
use std::ptr;

use super::bindings as mj;
use super::{Model, MujocoError, ObjectKind, Simulation};

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("cannot load libEGL.so.1 ({0}); install Debian's libegl1 and libegl-mesa0 (scripts/setup.sh does)")]
    NoEgl(String),
    #[error("libEGL has no function {0}")]
    MissingFunction(&'static str),
    #[error("no EGL display offers an OpenGL context ({0}); install Debian's libegl-mesa0 and libgl1-mesa-dri for software rendering")]
    NoDisplay(String),
    #[error("EGL call {call} failed with error 0x{code:04x}")]
    Egl { call: &'static str, code: i32 },
    #[error("the frame size {width}x{height} is outside 16x16 to 4096x4096")]
    BadSize { width: usize, height: usize },
    #[error(transparent)]
    Camera(#[from] MujocoError),
    #[error("MuJoCo could not make its OpenGL context (is the EGL context current?)")]
    NoMujocoContext,
}

// EGL's types and the constants used here (Khronos `egl.h`, `eglext.h`).
type Display = *mut c_void;
type Config = *mut c_void;
type Context = *mut c_void;
type Int = i32;
const NONE: Int = 0x3038;
const RED_SIZE: Int = 0x3024;
const GREEN_SIZE: Int = 0x3023;
const BLUE_SIZE: Int = 0x3022;
const ALPHA_SIZE: Int = 0x3021;
const DEPTH_SIZE: Int = 0x3025;
const STENCIL_SIZE: Int = 0x3026;
const SURFACE_TYPE: Int = 0x3033;
const PBUFFER_BIT: Int = 0x0001;
const RENDERABLE_TYPE: Int = 0x3040;
const OPENGL_BIT: Int = 0x0008;
const OPENGL_API: u32 = 0x30A2;
const PLATFORM_DEVICE_EXT: u32 = 0x313F;
const PLATFORM_SURFACELESS_MESA: u32 = 0x31DD;

/// The EGL functions this uses, from a libEGL opened in global scope.
struct Egl {
    get_proc_address: unsafe extern "C" fn(*const c_char) -> *mut c_void,
    get_error: unsafe extern "C" fn() -> Int,
    initialize: unsafe extern "C" fn(Display, *mut Int, *mut Int) -> u32,
    choose_config: unsafe extern "C" fn(Display, *const Int, *mut Config, Int, *mut Int) -> u32,
    bind_api: unsafe extern "C" fn(u32) -> u32,
    create_context: unsafe extern "C" fn(Display, Config, Context, *const Int) -> Context,
    destroy_context: unsafe extern "C" fn(Display, Context) -> u32,
    make_current: unsafe extern "C" fn(Display, *mut c_void, *mut c_void, Context) -> u32,
}

type GetPlatformDisplay = unsafe extern "C" fn(u32, *mut c_void, *const Int) -> Display;
type QueryDevices = unsafe extern "C" fn(Int, *mut *mut c_void, *mut Int) -> u32;

impl Egl {
    fn load() -> Result<Self, RenderError> {
        // SAFETY: dlopen with a constant NUL-terminated name; the handle is
        // never closed, so the symbols stay valid for the process's life.
        let handle =
            unsafe { libc::dlopen(c"libEGL.so.1".as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
        if handle.is_null() {
            // SAFETY: dlerror returns a NUL-terminated message or null.
            let message = unsafe { libc::dlerror() };
            let message = if message.is_null() {
                "not found".to_string()
            } else {
                unsafe { CStr::from_ptr(message) }
                    .to_string_lossy()
                    .into_owned()
            };
            return Err(RenderError::NoEgl(message));
        }
        macro_rules! symbol {
            ($name:literal) => {{
                // SAFETY: the handle is valid; the symbol's C signature is the
                // one in Khronos' egl.h that the field's type spells out.
                let f = unsafe { libc::dlsym(handle, concat!($name, "\0").as_ptr().cast()) };
                if f.is_null() {
                    return Err(RenderError::MissingFunction($name));
                }
                unsafe { std::mem::transmute::<*mut c_void, _>(f) }
            }};
        }
        Ok(Self {
            get_proc_address: symbol!("eglGetProcAddress"),
            get_error: symbol!("eglGetError"),
            initialize: symbol!("eglInitialize"),
            choose_config: symbol!("eglChooseConfig"),
            bind_api: symbol!("eglBindAPI"),
            create_context: symbol!("eglCreateContext"),
            destroy_context: symbol!("eglDestroyContext"),
            make_current: symbol!("eglMakeCurrent"),
        })
    }

    fn extension<T>(&self, name: &CStr) -> Option<T> {
        assert_eq!(std::mem::size_of::<T>(), std::mem::size_of::<*mut c_void>());
        // SAFETY: a NUL-terminated name; the caller names the function's type.
        let f = unsafe { (self.get_proc_address)(name.as_ptr()) };
        (!f.is_null()).then(|| unsafe { std::mem::transmute_copy::<*mut c_void, T>(&f) })
    }

    fn error(&self, call: &'static str) -> RenderError {
        // SAFETY: no arguments.
        let code = unsafe { (self.get_error)() };
        RenderError::Egl { call, code }
    }

    /// An initialised display: the first EGL device (a GPU where the driver
    /// offers one, else Mesa's software device), else Mesa's surfaceless one.
    fn display(&self) -> Result<Display, RenderError> {
        let get_display: GetPlatformDisplay = self
            .extension(c"eglGetPlatformDisplayEXT")
            .ok_or(RenderError::MissingFunction("eglGetPlatformDisplayEXT"))?;
        let mut candidates = Vec::new();
        if let Some(query) = self.extension::<QueryDevices>(c"eglQueryDevicesEXT") {
            let mut devices = [ptr::null_mut(); 8];
            let mut count = 0;
            // SAFETY: the array holds 8 device handles.
            if unsafe { query(8, devices.as_mut_ptr(), &mut count) } != 0 {
                for &device in &devices[..count.clamp(0, 8) as usize] {
                    candidates.push((PLATFORM_DEVICE_EXT, device));
                }
            }
        }
        candidates.push((PLATFORM_SURFACELESS_MESA, ptr::null_mut()));
        let mut tried = Vec::new();
        for (platform, native) in candidates {
            // SAFETY: a platform enum and its native handle, no attributes.
            let display = unsafe { get_display(platform, native, ptr::null()) };
            if display.is_null() {
                tried.push(format!("platform 0x{platform:x}: no display"));
                continue;
            }
            let (mut major, mut minor) = (0, 0);
            // SAFETY: a display from eglGetPlatformDisplayEXT.
            if unsafe { (self.initialize)(display, &mut major, &mut minor) } != 0 {
                return Ok(display);
            }
            // SAFETY: no arguments.
            let code = unsafe { (self.get_error)() };
            tried.push(format!(
                "platform 0x{platform:x}: eglInitialize error 0x{code:04x}"
            ));
        }
        Err(RenderError::NoDisplay(tried.join("; ")))
    }
}

/// A current OpenGL context with no surface (MuJoCo renders into its own
/// offscreen framebuffer).
struct GlContext {
    egl: Egl,
    display: Display,
    context: Context,
}

impl GlContext {
    fn new() -> Result<Self, RenderError> {
        let egl = Egl::load()?;
        let display = egl.display()?;
        let attributes = [
            RED_SIZE,
            8,
            GREEN_SIZE,
            8,
            BLUE_SIZE,
            8,
            ALPHA_SIZE,
            8,
            DEPTH_SIZE,
            24,
            STENCIL_SIZE,
            8,
            SURFACE_TYPE,
            PBUFFER_BIT,
            RENDERABLE_TYPE,
            OPENGL_BIT,
            NONE,
        ];
        let mut config = ptr::null_mut();
        let mut found = 0;
        // SAFETY: a NONE-terminated attribute list and room for one config.
        let chosen = unsafe {
            (egl.choose_config)(display, attributes.as_ptr(), &mut config, 1, &mut found)
        };
        if chosen == 0 || found < 1 {
            return Err(RenderError::NoDisplay(
                "no RGBA8 config with depth and stencil renders OpenGL".into(),
            ));
        }
        // SAFETY: a valid enum.
        if unsafe { (egl.bind_api)(OPENGL_API) } == 0 {
            return Err(egl.error("eglBindAPI"));
        }
        // SAFETY: display and config from above, no share context, no attributes.
        let context =
            unsafe { (egl.create_context)(display, config, ptr::null_mut(), ptr::null()) };
        if context.is_null() {
            return Err(egl.error("eglCreateContext"));
        }
        // SAFETY: surfaceless: the context is current without a surface.
        if unsafe { (egl.make_current)(display, ptr::null_mut(), ptr::null_mut(), context) } == 0 {
            return Err(egl.error("eglMakeCurrent"));
        }
        Ok(Self {
            egl,
            display,
            context,
        })
    }
}

impl GlContext {
    /// Makes this context the thread's current one (another renderer's may be).
    fn make_current(&self) {
        // SAFETY: display and context are this context's, alive until drop.
        unsafe {
            (self.egl.make_current)(self.display, ptr::null_mut(), ptr::null_mut(), self.context);
        }
    }
}

impl Drop for GlContext {
    fn drop(&mut self) {
        // SAFETY: the handles were made by this context and are released once.
        unsafe {
            (self.egl.make_current)(
                self.display,
                ptr::null_mut(),
                ptr::null_mut(),
                ptr::null_mut(),
            );
            (self.egl.destroy_context)(self.display, self.context);
        }
        // The display is not terminated: EGL shares one per platform and
        // device across the process, and another renderer may be using it.
    }
}

/// One RGB frame, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// Renders a model's scene from one of its cameras into RGB frames. Owns the
/// OpenGL context, which is current on the thread that made it: make, use and
/// drop a renderer on one thread.
pub struct Renderer {
    /// The model the scene and context were made for.
    model: *const mj::mjModel,
    width: usize,
    height: usize,
    camera: mj::mjvCamera,
    option: mj::mjvOption,
    scene: Box<mj::mjvScene>,
    context: Box<mj::mjrContext>,
    /// Released after `drop` has freed MuJoCo's OpenGL objects, which need it
    /// current.
    gl: GlContext,
}

impl Renderer {
    /// A renderer of `model` from its camera `camera` (the Adroit models define
    /// `fixed` and `vil_camera`) at `width` x `height`.
    pub fn new(
        model: &mut Model,
        camera: &str,
        width: usize,
        height: usize,
    ) -> Result<Self, RenderError> {
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(RenderError::BadSize { width, height });
        }
        let camera_id = model.id(ObjectKind::Camera, camera)?;
        let gl = GlContext::new()?;
        // The offscreen buffer is sized from the model's visual settings.
        model.raw_mut().vis.global.offwidth = width as i32;
        model.raw_mut().vis.global.offheight = height as i32;
        // SAFETY: MuJoCo's default-initialisers fill plain structs; make* take
        // a valid model and allocate what the free* calls in Drop release.
        unsafe {
            let mut cam = std::mem::zeroed::<mj::mjvCamera>();
            mj::mjv_defaultCamera(&mut cam);
            cam.type_ = mj::mjtCamera_::mjCAMERA_FIXED as i32;
            cam.fixedcamid = camera_id as i32;
            let mut option = std::mem::zeroed::<mj::mjvOption>();
            mj::mjv_defaultOption(&mut option);
            let mut scene: Box<mj::mjvScene> = Box::new(std::mem::zeroed());
            mj::mjv_defaultScene(scene.as_mut());
            mj::mjv_makeScene(model.raw(), scene.as_mut(), 2000);
            let mut context: Box<mj::mjrContext> = Box::new(std::mem::zeroed());
            mj::mjr_defaultContext(context.as_mut());
            mj::mjr_makeContext(
                model.raw(),
                context.as_mut(),
                mj::mjtFontScale_::mjFONTSCALE_100 as i32,
            );
            if context.offFBO == 0 {
                mj::mjv_freeScene(scene.as_mut());
                mj::mjr_freeContext(context.as_mut());
                return Err(RenderError::NoMujocoContext);
            }
            mj::mjr_setBuffer(mj::mjtFramebuffer_::mjFB_OFFSCREEN as i32, context.as_mut());
            Ok(Self {
                model: model.raw(),
                width,
                height,
                camera: cam,
                option,
                scene,
                context,
                gl,
            })
        }
    }

    /// OpenGL's name for what renders (`llvmpipe ...` for Mesa's software
    /// renderer, the card's name on a GPU).
    pub fn gl_renderer(&self) -> String {
        const GL_RENDERER: u32 = 0x1F01;
        type GetString = unsafe extern "C" fn(u32) -> *const c_char;
        let Some(get_string) = self.gl.egl.extension::<GetString>(c"glGetString") else {
            return "unknown".into();
        };
        // SAFETY: the context is current; glGetString returns a static string.
        let name = unsafe { get_string(GL_RENDERER) };
        if name.is_null() {
            return "unknown".into();
        }
        unsafe { CStr::from_ptr(name) }
            .to_string_lossy()
            .into_owned()
    }

    /// The simulation's current state as a frame, with `caption` written in
    /// the top-left corner (lines split by `\n`; none when empty).
    pub fn render(&mut self, sim: &mut Simulation, caption: &str) -> Frame {
        let viewport = mj::mjrRect {
            left: 0,
            bottom: 0,
            width: self.width as i32,
            height: self.height as i32,
        };
        // MuJoCo's overlay holds lines of fewer than 500 bytes.
        let caption: String = caption
            .replace('\0', " ")
            .lines()
            .map(|line| line.chars().take(200).collect::<String>())
            .collect::<Vec<_>>()
            .join("\n");
        let caption = CString::new(caption).expect("no NUL bytes left");
        let mut rgb = vec![0u8; 3 * self.width * self.height];
        let model: *const mj::mjModel = sim.model().raw();
        assert_eq!(
            model, self.model,
            "a renderer draws the model it was made for"
        );
        self.gl.make_current();
        // SAFETY: model and data belong to `sim`; the scene and context were
        // made for this model; rgb holds width x height x 3 bytes.
        unsafe {
            mj::mjv_updateScene(
                model,
                sim.data_mut(),
                &self.option,
                ptr::null(),
                &mut self.camera,
                mj::mjtCatBit_::mjCAT_ALL as i32,
                self.scene.as_mut(),
            );
            mj::mjr_render(viewport, self.scene.as_mut(), self.context.as_ref());
            if !caption.as_bytes().is_empty() {
                mj::mjr_overlay(
                    mj::mjtFont_::mjFONT_NORMAL as i32,
                    mj::mjtGridPos_::mjGRID_TOPLEFT as i32,
                    viewport,
                    caption.as_ptr(),
                    ptr::null(),
                    self.context.as_ref(),
                );
            }
            mj::mjr_readPixels(
                rgb.as_mut_ptr(),
                ptr::null_mut(),
                viewport,
                self.context.as_ref(),
            );
        }
        // OpenGL's rows run bottom to top.
        let row = 3 * self.width;
        let flipped: Vec<u8> = rgb.chunks_exact(row).rev().flatten().copied().collect();
        Frame {
            width: self.width,
            height: self.height,
            rgb: flipped,
        }
    }
}

impl Drop for Renderer {
    fn drop(&mut self) {
        self.gl.make_current();
        // SAFETY: made in `new`, freed once, while the OpenGL context is current.
        unsafe {
            mj::mjr_freeContext(self.context.as_mut());
            mj::mjv_freeScene(self.scene.as_mut());
        }
    }
}
