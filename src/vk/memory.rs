//! Buffers through gpu-allocator, with typed upload and download.
//!
//! On unified-memory devices (lavapipe, integrated GPUs) buffers are
//! host-visible and uploads are a memcpy; on discrete GPUs they are
//! device-local and go through a staging buffer and a copy on the queue.

use std::sync::Arc;

use ash::vk;
use gpu_allocator::MemoryLocation;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};

use super::context::{Context, Shared};
use crate::error::{Error, Result};

/// A storage buffer. Freed when dropped (after the caller's GPU work that uses
/// it has completed: nbf does not track in-flight use of caller-recorded work).
pub struct Buffer {
    shared: Arc<Shared>,
    raw: vk::Buffer,
    alloc: Option<Allocation>,
    size: u64,
    name: String,
}

/// A byte range of a buffer, as bound to one descriptor.
#[derive(Clone, Copy, Debug)]
pub struct BufferRange {
    /// The buffer.
    pub buffer: vk::Buffer,
    /// Start in bytes.
    pub offset: u64,
    /// Length in bytes.
    pub range: u64,
}

impl Buffer {
    /// The Vulkan buffer.
    pub fn raw(&self) -> vk::Buffer {
        self.raw
    }
    /// Size in bytes.
    pub fn size(&self) -> u64 {
        self.size
    }
    /// The name it was created with (errors, profiles).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The whole buffer as one binding.
    pub fn whole(&self) -> BufferRange {
        BufferRange {
            buffer: self.raw,
            offset: 0,
            range: self.size,
        }
    }
    /// `len` bytes from `offset` (checked against the buffer's size).
    pub fn range(&self, offset: u64, len: u64) -> Result<BufferRange> {
        if offset.checked_add(len).is_none_or(|e| e > self.size) {
            return Err(Error::arg(
                &self.name,
                format!(
                    "range {offset}+{len} is outside the buffer ({} bytes)",
                    self.size
                ),
            ));
        }
        Ok(BufferRange {
            buffer: self.raw,
            offset,
            range: len,
        })
    }
    fn host_slice_mut(&mut self) -> Option<&mut [u8]> {
        self.alloc.as_mut().and_then(|a| a.mapped_slice_mut())
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        // SAFETY: the buffer belongs to this device and is not in use (see type docs).
        unsafe { self.shared.device.destroy_buffer(self.raw, None) };
        if let Some(a) = self.alloc.take()
            && let Ok(mut al) = self.shared.allocator().lock()
        {
            let _ = al.free(a);
        }
    }
}

impl Context {
    /// Creates a storage buffer of `size` bytes (at least 16), usable as a
    /// transfer source and destination too.
    pub fn create_buffer(&self, name: &str, size: u64) -> Result<Buffer> {
        let location = if self.caps().unified_memory && !self.shared.force_staging {
            MemoryLocation::CpuToGpu
        } else {
            MemoryLocation::GpuOnly
        };
        self.create_buffer_at(name, size, location)
    }

    pub(crate) fn create_buffer_at(
        &self,
        name: &str,
        size: u64,
        location: MemoryLocation,
    ) -> Result<Buffer> {
        let size = size.max(16).next_multiple_of(16);
        let sh = &self.shared;
        let bci = vk::BufferCreateInfo::default()
            .size(size)
            .usage(
                vk::BufferUsageFlags::STORAGE_BUFFER
                    | vk::BufferUsageFlags::UNIFORM_BUFFER
                    | vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER
                    | vk::BufferUsageFlags::TRANSFER_SRC
                    | vk::BufferUsageFlags::TRANSFER_DST,
            )
            .sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid create info.
        let raw = unsafe { sh.device.create_buffer(&bci, None) }.map_err(|e| {
            Error::arg(
                &format!("buffer {name:?}"),
                format!("vkCreateBuffer of {size} bytes failed: {e}"),
            )
        })?;
        // SAFETY: raw is a live buffer.
        let req = unsafe { sh.device.get_buffer_memory_requirements(raw) };
        let alloc = sh
            .allocator()
            .lock()
            .map_err(|_| Error::arg(name, "allocator lock poisoned"))?
            .allocate(&AllocationCreateDesc {
                name,
                requirements: req,
                location,
                linear: true,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            });
        let alloc = match alloc {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: nothing bound yet.
                unsafe { sh.device.destroy_buffer(raw, None) };
                return Err(Error::Alloc {
                    what: format!("buffer {name:?}"),
                    bytes: size,
                    source: e,
                });
            }
        };
        // Wrap first, so an error below frees both.
        let buf = Buffer {
            shared: sh.clone(),
            raw,
            alloc: Some(alloc),
            size,
            name: name.to_string(),
        };
        let a = buf.alloc.as_ref().expect("just set");
        // SAFETY: fresh allocation of the required size and alignment.
        unsafe { sh.device.bind_buffer_memory(raw, a.memory(), a.offset()) }
            .map_err(Error::vk("vkBindBufferMemory"))?;
        Ok(buf)
    }

    /// Creates a buffer holding `data`.
    pub fn buffer_from<T: bytemuck::Pod>(&self, name: &str, data: &[T]) -> Result<Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buf = self.create_buffer(name, bytes.len() as u64)?;
        self.upload(&buf, 0, data)?;
        Ok(buf)
    }

    /// Writes `data` at byte `offset` (waits for completion on staged devices).
    pub fn upload<T: bytemuck::Pod>(&self, buf: &Buffer, offset: u64, data: &[T]) -> Result<()> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        buf.range(offset, bytes.len() as u64)?;
        if bytes.is_empty() {
            return Ok(());
        }
        if !self.shared.force_staging
            && buf.alloc.as_ref().is_some_and(|a| a.mapped_ptr().is_some())
        {
            // SAFETY: mapped host-coherent (gpu-allocator maps HOST_VISIBLE
            // memory; CpuToGpu picks coherent types) memory of at least
            // offset+len bytes, not in use by the device (see Buffer docs).
            let dst = unsafe {
                let p = buf.alloc.as_ref().unwrap().mapped_ptr().unwrap().as_ptr() as *mut u8;
                std::slice::from_raw_parts_mut(p.add(offset as usize), bytes.len())
            };
            dst.copy_from_slice(bytes);
            return Ok(());
        }
        let mut staging = self.create_buffer_at(
            "staging-upload",
            bytes.len() as u64,
            MemoryLocation::CpuToGpu,
        )?;
        staging
            .host_slice_mut()
            .ok_or_else(|| Error::arg("staging-upload", "staging memory is not mapped"))?
            [..bytes.len()]
            .copy_from_slice(bytes);
        self.submit_and_wait(|cmd| {
            let region = [vk::BufferCopy {
                src_offset: 0,
                dst_offset: offset,
                size: bytes.len() as u64,
            }];
            // SAFETY: both buffers live and large enough.
            unsafe {
                self.device()
                    .cmd_copy_buffer(cmd, staging.raw, buf.raw, &region)
            };
            Ok(())
        })
    }

    /// Reads `count` elements of `T` from byte `offset`.
    pub fn download<T: bytemuck::Pod>(
        &self,
        buf: &Buffer,
        offset: u64,
        count: usize,
    ) -> Result<Vec<T>> {
        let len = (count * std::mem::size_of::<T>()) as u64;
        buf.range(offset, len)?;
        let mut out = vec![T::zeroed(); count];
        if len == 0 {
            return Ok(out);
        }
        let dst: &mut [u8] = bytemuck::cast_slice_mut(&mut out);
        if let Some(p) = buf
            .alloc
            .as_ref()
            .and_then(|a| a.mapped_ptr())
            .filter(|_| !self.shared.force_staging)
        {
            // SAFETY: mapped memory of at least offset+len bytes; the device
            // is done with it (run() waits; callers of record() wait).
            let src = unsafe {
                std::slice::from_raw_parts(
                    (p.as_ptr() as *const u8).add(offset as usize),
                    len as usize,
                )
            };
            dst.copy_from_slice(src);
            return Ok(out);
        }
        let staging = self.create_buffer_at("staging-download", len, MemoryLocation::GpuToCpu)?;
        self.submit_and_wait(|cmd| {
            let region = [vk::BufferCopy {
                src_offset: offset,
                dst_offset: 0,
                size: len,
            }];
            // SAFETY: both buffers live and large enough.
            unsafe {
                self.device()
                    .cmd_copy_buffer(cmd, buf.raw, staging.raw, &region)
            };
            Ok(())
        })?;
        let p = staging
            .alloc
            .as_ref()
            .and_then(|a| a.mapped_slice())
            .ok_or_else(|| Error::arg("staging-download", "staging memory is not mapped"))?;
        dst.copy_from_slice(&p[..len as usize]);
        Ok(out)
    }
}
