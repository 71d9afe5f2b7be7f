//! Where a kernel writes: an output that may start uninitialised, and the raw pointer that
//! parallel tasks writing disjoint parts of it share.

use std::marker::PhantomData;
use std::mem::MaybeUninit;

/// The output of one kernel call: `len` values that the kernel writes, each before it is
/// read, so that a fresh buffer needs no zero-filling first (the linear layers' outputs are
/// hundreds of megabytes a prefix pass).
pub struct Output<'a> {
    pub(crate) ptr: *mut f32,
    pub(crate) len: usize,
    _buffer: PhantomData<&'a mut [MaybeUninit<f32>]>,
}

impl<'a> Output<'a> {
    /// An output over a buffer whose values need not be initialised.
    pub fn uninit(y: &'a mut [MaybeUninit<f32>]) -> Self {
        Self {
            ptr: y.as_mut_ptr().cast(),
            len: y.len(),
            _buffer: PhantomData,
        }
    }

    pub(crate) fn zero(&mut self) {
        // SAFETY: ptr is valid for len writes; 0u32 bits are 0.0f32.
        unsafe { std::ptr::write_bytes(self.ptr, 0, self.len) };
    }

    /// # Safety
    /// Every one of the `len` values has been written.
    pub(crate) unsafe fn written(self) -> &'a mut [f32] {
        std::slice::from_raw_parts_mut(self.ptr, self.len)
    }
}

impl<'a> From<&'a mut [f32]> for Output<'a> {
    fn from(y: &'a mut [f32]) -> Self {
        Self {
            ptr: y.as_mut_ptr(),
            len: y.len(),
            _buffer: PhantomData,
        }
    }
}

/// The output pointer handed to parallel tasks that each write disjoint parts of it.
#[derive(Clone, Copy)]
pub(crate) struct SendPtr(pub(crate) *mut f32);
impl SendPtr {
    /// The pointer. A method rather than the field, so that a closure using it captures the
    /// whole (Send) SendPtr and not the bare (non-Send) pointer field.
    pub(crate) fn get(self) -> *mut f32 {
        self.0
    }
}

// SAFETY: every task holding a copy writes only its own, disjoint elements.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}
