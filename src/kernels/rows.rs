//! `Rows`: a batch of N vectors on the device in the layout every kernel
//! reads and writes: row-major, each row padded to a multiple of 8 elements
//! (16 bytes of fp16, so one `uvec4` load never straddles two rows), padding
//! zero, elements fp16 or fp32 according to the precision.

use crate::error::{Error, Result};
use crate::kernels::Precision;
use crate::vk::{Buffer, Context};

/// Row padding in elements.
pub const ROW_ALIGN: usize = 8;

/// Rows of activations in a device buffer (row-major, rows padded to
/// `ROW_ALIGN` (8) with zeros, fp16 or fp32).
///
/// Threads: `Send + Sync`; writes take `&self` and are the caller's to order.
pub struct Rows {
    /// The device buffer.
    pub buffer: Buffer,
    /// Rows.
    pub n: usize,
    /// Values per row.
    pub cols: usize,
    /// Row stride in elements (cols rounded up to `ROW_ALIGN` (8)).
    pub stride: usize,
    /// Storage type (fp16 or fp32).
    pub precision: Precision,
}

impl Rows {
    /// The row stride for `cols` values.
    pub fn stride_for(cols: usize) -> usize {
        cols.div_ceil(ROW_ALIGN).max(1) * ROW_ALIGN
    }

    /// Bytes of `n` rows of `cols` values.
    pub fn bytes_for(n: usize, cols: usize, precision: Precision) -> u64 {
        (n * Self::stride_for(cols) * precision.storage_bytes()) as u64
    }

    /// Uninitialized-content rows (zero on lavapipe; write before reading).
    pub fn new(
        ctx: &Context,
        name: &str,
        n: usize,
        cols: usize,
        precision: Precision,
    ) -> Result<Rows> {
        if cols == 0 {
            return Err(Error::arg(name, "rows with 0 columns"));
        }
        let buffer = ctx.create_buffer(name, Self::bytes_for(n, cols, precision))?;
        Ok(Rows {
            buffer,
            n,
            cols,
            stride: Self::stride_for(cols),
            precision,
        })
    }

    /// Uploads `data` (n × cols, row-major f32), converting to the storage
    /// type (see [`Rows::write`] for what is refused and what is clamped).
    pub fn upload(
        ctx: &Context,
        name: &str,
        data: &[f32],
        n: usize,
        cols: usize,
        precision: Precision,
    ) -> Result<Rows> {
        check_values(name, data, (n, cols), |v: &f32| v.is_finite())?;
        let rows = Rows::new(ctx, name, n, cols, precision)?;
        rows.write(ctx, data)?;
        Ok(rows)
    }

    /// Overwrites the contents with `data` (n × cols f32). NaN and ±Inf are
    /// refused (the error names the buffer, row and column); finite values
    /// beyond fp16's ±65504 are clamped for fp16 storage, and their number is
    /// returned (0 for fp32 storage).
    pub fn write(&self, ctx: &Context, data: &[f32]) -> Result<usize> {
        check_values(self.buffer.name(), data, (self.n, self.cols), |v: &f32| {
            v.is_finite()
        })?;
        let s = self.stride;
        match self.precision {
            Precision::F32 => {
                let mut v = vec![0f32; self.n * s];
                for (r, src) in data.chunks_exact(self.cols).enumerate() {
                    v[r * s..r * s + self.cols].copy_from_slice(src);
                }
                ctx.upload(&self.buffer, 0, &v)?;
                Ok(0)
            }
            _ => {
                let max = half::f16::MAX.to_f32();
                let mut clamped = 0;
                let mut v = vec![half::f16::ZERO; self.n * s];
                for (r, src) in data.chunks_exact(self.cols).enumerate() {
                    for (d, &x) in v[r * s..r * s + self.cols].iter_mut().zip(src) {
                        if x.abs() > max {
                            clamped += 1;
                        }
                        *d = half::f16::from_f32(x.clamp(-max, max));
                    }
                }
                ctx.upload(&self.buffer, 0, &v)?;
                Ok(clamped)
            }
        }
    }

    /// Uploads fp16 values (n × cols, row-major) as they are: fp16 storage
    /// takes them without a conversion, fp32 storage widens them (exactly).
    /// NaN and ±Inf are refused as by [`Rows::write`].
    pub fn upload_f16(
        ctx: &Context,
        name: &str,
        data: &[half::f16],
        n: usize,
        cols: usize,
        precision: Precision,
    ) -> Result<Rows> {
        check_values(name, data, (n, cols), |v: &half::f16| v.is_finite())?;
        let rows = Rows::new(ctx, name, n, cols, precision)?;
        let s = rows.stride;
        match precision {
            Precision::F32 => {
                let mut v = vec![0f32; n * s];
                for (r, src) in data.chunks_exact(cols.max(1)).enumerate() {
                    for (d, x) in v[r * s..r * s + cols].iter_mut().zip(src) {
                        *d = x.to_f32();
                    }
                }
                ctx.upload(&rows.buffer, 0, &v)?;
            }
            _ => {
                let mut v = vec![half::f16::ZERO; n * s];
                for (r, src) in data.chunks_exact(cols.max(1)).enumerate() {
                    v[r * s..r * s + cols].copy_from_slice(src);
                }
                ctx.upload(&rows.buffer, 0, &v)?;
            }
        }
        Ok(rows)
    }

    /// Downloads as n × cols fp16 (padding dropped): fp16 storage as it
    /// is, fp32 storage rounded to nearest (beyond ±65504: ±Inf).
    pub fn read_f16(&self, ctx: &Context) -> Result<Vec<half::f16>> {
        let s = self.stride;
        let mut out = Vec::with_capacity(self.n * self.cols);
        match self.precision {
            Precision::F32 => {
                let v: Vec<f32> = ctx.download(&self.buffer, 0, self.n * s)?;
                for r in 0..self.n {
                    out.extend(
                        v[r * s..r * s + self.cols]
                            .iter()
                            .map(|&x| half::f16::from_f32(x)),
                    );
                }
            }
            _ => {
                let v: Vec<half::f16> = ctx.download(&self.buffer, 0, self.n * s)?;
                for r in 0..self.n {
                    out.extend_from_slice(&v[r * s..r * s + self.cols]);
                }
            }
        }
        Ok(out)
    }

    /// Downloads as n × cols f32 (padding dropped).
    pub fn read(&self, ctx: &Context) -> Result<Vec<f32>> {
        let s = self.stride;
        let mut out = Vec::with_capacity(self.n * self.cols);
        match self.precision {
            Precision::F32 => {
                let v: Vec<f32> = ctx.download(&self.buffer, 0, self.n * s)?;
                for r in 0..self.n {
                    out.extend_from_slice(&v[r * s..r * s + self.cols]);
                }
            }
            _ => {
                let v: Vec<half::f16> = ctx.download(&self.buffer, 0, self.n * s)?;
                for r in 0..self.n {
                    out.extend(v[r * s..r * s + self.cols].iter().map(|h| h.to_f32()));
                }
            }
        }
        Ok(out)
    }

    /// Downloads the raw padded rows (to check the padding contract).
    pub fn read_padded(&self, ctx: &Context) -> Result<Vec<f32>> {
        let len = self.n * self.stride;
        Ok(match self.precision {
            Precision::F32 => ctx.download(&self.buffer, 0, len)?,
            _ => ctx
                .download::<half::f16>(&self.buffer, 0, len)?
                .iter()
                .map(|h| h.to_f32())
                .collect(),
        })
    }

    /// Records a copy of the first `count` values of row 0 into `dst`'s
    /// row 0 from column `at`, on the device (a transfer: the caller places
    /// the barriers). Both must store the same type.
    pub fn record_copy_into(
        &self,
        rec: &mut crate::vk::Recorder<'_>,
        dst: &Rows,
        at: usize,
        count: usize,
    ) -> Result<()> {
        if self.precision.storage_bytes() != dst.precision.storage_bytes()
            || count > self.cols
            || at + count > dst.cols
        {
            return Err(Error::arg(
                dst.buffer.name(),
                format!(
                    "a copy of {count} values of {} ({:?}, {} wide) to column {at} of {} wide {:?} rows",
                    self.buffer.name(),
                    self.precision,
                    self.cols,
                    dst.cols,
                    dst.precision
                ),
            ));
        }
        let b = self.precision.storage_bytes() as u64;
        rec.copy_buffer(
            (&self.buffer, 0),
            (&dst.buffer, at as u64 * b),
            count as u64 * b,
        )
    }

    /// Records a write of `values` into row 0 from column `at`, inside the
    /// command buffer (fp32 rows only; a transfer: the caller places the
    /// barriers). NaN and ±Inf are refused as by [`Rows::write`].
    pub fn record_write(
        &self,
        rec: &mut crate::vk::Recorder<'_>,
        at: usize,
        values: &[f32],
    ) -> Result<()> {
        if self.precision != Precision::F32 || at + values.len() > self.cols {
            return Err(Error::arg(
                self.buffer.name(),
                format!(
                    "a recorded write of {} values at column {at} of {} wide {:?} rows (fp32 only)",
                    values.len(),
                    self.cols,
                    self.precision
                ),
            ));
        }
        if values.is_empty() {
            return Ok(());
        }
        check_values(self.buffer.name(), values, (1, values.len()), |v: &f32| {
            v.is_finite()
        })?;
        rec.update_buffer(&self.buffer, at as u64 * 4, bytemuck::cast_slice(values))
    }

    /// Bytes per row.
    pub fn row_bytes(&self) -> u64 {
        (self.stride * self.precision.storage_bytes()) as u64
    }

    /// Checks a kernel's input and output rows: widths, row counts, precision.
    pub(crate) fn check_io(
        kernel: &str,
        x: &Rows,
        y: &Rows,
        cols_in: usize,
        cols_out: usize,
        precision: Precision,
    ) -> Result<()> {
        if x.cols != cols_in || y.cols != cols_out || x.n != y.n {
            return Err(Error::arg(
                kernel,
                format!(
                    "x is {}x{}, y is {}x{}, the kernel maps {cols_in} -> {cols_out} per row",
                    x.n, x.cols, y.n, y.cols
                ),
            ));
        }
        if x.precision != precision || y.precision != precision {
            return Err(Error::arg(
                kernel,
                format!(
                    "x is {:?}, y is {:?}, the kernel is {:?}",
                    x.precision, y.precision, precision
                ),
            ));
        }
        Ok(())
    }

    /// Rows per dispatch when `x` is bound as a texel buffer and `y` as a
    /// storage buffer, and at most `max_rows` (see
    /// [`crate::kernels::dense::chunk_rows`]).
    pub(crate) fn texel_to_storage_chunk(
        lim: &crate::vk::Limits,
        x: &Rows,
        y: &Rows,
        max_rows: usize,
    ) -> Result<usize> {
        crate::kernels::dense::chunk_rows(
            &[
                (
                    x.row_bytes(),
                    lim.max_texel_buffer_elements * 16,
                    lim.min_texel_buffer_offset_alignment,
                ),
                (
                    y.row_bytes(),
                    lim.max_storage_buffer_range,
                    lim.min_storage_buffer_offset_alignment,
                ),
                // The row cap, as a binding of one byte per row with no alignment.
                (1, max_rows as u64, 1),
            ],
            x.n,
        )
    }
}

/// Refuses `data` unless it holds `n` rows of `cols` values, all finite
/// (the error names `name` and, for a value, its row and column).
fn check_values<T: std::fmt::Display>(
    name: &str,
    data: &[T],
    (n, cols): (usize, usize),
    finite: impl Fn(&T) -> bool,
) -> Result<()> {
    if data.len() != n * cols {
        return Err(Error::arg(
            name,
            format!("{} values given for {n} rows of {cols}", data.len()),
        ));
    }
    match data.iter().position(|v| !finite(v)) {
        None => Ok(()),
        Some(i) => Err(Error::arg(
            name,
            format!(
                "value {} at row {} column {} is not finite",
                data[i],
                i / cols,
                i % cols
            ),
        )),
    }
}
