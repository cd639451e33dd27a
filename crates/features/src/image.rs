//! Borrowed and owned 8-bit grey images with a row stride.

use crate::FeatureError;

/// A borrowed 8-bit grey image: `height` rows of `width` pixels, row `y` starting at
/// `y * stride`. Built zero-copy over numpy arrays, shared memory or `image::GrayImage`.
#[derive(Clone, Copy, Debug)]
pub struct GrayView<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a> GrayView<'a> {
    /// A view of tightly packed rows (`stride == width`).
    pub fn new(data: &'a [u8], width: usize, height: usize) -> Result<Self, FeatureError> {
        Self::with_stride(data, width, height, width)
    }

    /// A view whose rows are `stride` bytes apart (`stride >= width`).
    pub fn with_stride(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, FeatureError> {
        if width == 0 || height == 0 {
            return Err(FeatureError::EmptyImage { width, height });
        }
        if stride < width {
            return Err(FeatureError::BadStride { width, stride });
        }
        let needed = (height - 1) * stride + width;
        if data.len() < needed {
            return Err(FeatureError::ImageTooShort {
                width,
                height,
                stride,
                needed,
                got: data.len(),
            });
        }
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// A view of an `image` crate grey buffer (no copy).
    pub fn from_image<C: std::ops::Deref<Target = [u8]>>(
        image: &'a image::ImageBuffer<image::Luma<u8>, C>,
    ) -> Result<Self, FeatureError> {
        let (w, h) = image.dimensions();
        Self::new(image.as_raw(), w as usize, h as usize)
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn stride(&self) -> usize {
        self.stride
    }
    /// The underlying bytes (rows `stride` apart; the last row may end early).
    pub fn data(&self) -> &'a [u8] {
        self.data
    }
    /// Row `y` (exactly `width` pixels). Panics when `y >= height`.
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        &self.data[y * self.stride..y * self.stride + self.width]
    }
    /// Pixel at (x, y). Panics when out of bounds.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.stride + x]
    }
}

/// An owned, tightly packed 8-bit grey image (pyramid levels, blurred levels).
#[derive(Clone, Debug, Default)]
pub struct GrayImage {
    pub(crate) data: Vec<u8>,
    pub(crate) width: usize,
    pub(crate) height: usize,
}

impl GrayImage {
    /// A black image.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            data: vec![0; width * height],
            width,
            height,
        }
    }

    /// Takes ownership of packed rows; `data.len()` must be `width * height`.
    pub fn from_vec(data: Vec<u8>, width: usize, height: usize) -> Result<Self, FeatureError> {
        if width == 0 || height == 0 {
            return Err(FeatureError::EmptyImage { width, height });
        }
        if data.len() != width * height {
            return Err(FeatureError::ImageTooShort {
                width,
                height,
                stride: width,
                needed: width * height,
                got: data.len(),
            });
        }
        Ok(Self {
            data,
            width,
            height,
        })
    }

    /// Resizes in place, reusing the allocation (contents unspecified).
    pub(crate) fn reshape(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.data.resize(width * height, 0);
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn as_slice(&self) -> &[u8] {
        &self.data
    }
    /// A borrowed view of this image.
    pub fn view(&self) -> GrayView<'_> {
        GrayView {
            data: &self.data,
            width: self.width,
            height: self.height,
            stride: self.width,
        }
    }
}
