//! Recording dispatches into a command buffer (the caller's or nbf's own),
//! with per-dispatch timestamps, descriptor binding and work splitting.
//!
//! # Synchronization contract for `record()`
//! A kernel's `record()` only records: it never submits and never waits.
//! - **Before** it, the caller makes the kernel's input buffers visible to
//!   compute-shader reads, e.g. after a transfer upload:
//!   `srcStage TRANSFER / srcAccess TRANSFER_WRITE -> dstStage COMPUTE_SHADER /
//!   dstAccess SHADER_READ`; after its own compute pass:
//!   `COMPUTE_SHADER / SHADER_WRITE -> COMPUTE_SHADER / SHADER_READ`.
//!   Outputs must not be in use by earlier work (WAR: `COMPUTE_SHADER ->
//!   COMPUTE_SHADER`, no access flags needed, or whatever stage read them).
//! - **Inside** a multi-dispatch kernel, nbf places the compute->compute
//!   barriers its own dispatches need.
//! - **After** it, outputs were written by `COMPUTE_SHADER` with
//!   `SHADER_WRITE`; the caller places a barrier from there to the consumer
//!   (e.g. `-> TRANSFER / TRANSFER_READ` before a copy, `-> HOST / HOST_READ`
//!   before mapping).
//! - Keep the [`Recording`] returned by [`Recorder::finish`] alive until the
//!   command buffer has completed (it owns descriptor pools and timestamp
//!   queries), and keep every bound buffer alive as long.

use std::sync::Arc;

use ash::vk;

use super::context::{Context, Limits, Shared};
use super::kernel::{Binding, Pipeline};
use super::memory::BufferRange;
use crate::error::{Error, Result};

const QUERIES_PER_POOL: u32 = 512;

/// Records nbf dispatches into one command buffer in the recording state.
pub struct Recorder<'a> {
    ctx: &'a Context,
    cmd: vk::CommandBuffer,
    pools: Vec<vk::DescriptorPool>,
    views: Vec<vk::BufferView>,
    query_pools: Vec<vk::QueryPool>,
    next_query: u32,
    labels: Vec<&'static str>,
    profile: bool,
}

/// What a recording leaves behind until its command buffer completes.
pub struct Recording {
    shared: Arc<Shared>,
    pools: Vec<vk::DescriptorPool>,
    views: Vec<vk::BufferView>,
    query_pools: Vec<vk::QueryPool>,
    labels: Vec<&'static str>,
}

impl Context {
    /// Starts recording into `cmd` (a primary command buffer of a pool on this
    /// context's queue family, already begun by the caller). With `profile`,
    /// every dispatch is bracketed by timestamps (when the queue supports them).
    pub fn recorder(&self, cmd: vk::CommandBuffer, profile: bool) -> Recorder<'_> {
        Recorder {
            ctx: self,
            cmd,
            pools: Vec::new(),
            views: Vec::new(),
            query_pools: Vec::new(),
            next_query: 0,
            labels: Vec::new(),
            profile: profile && self.caps().timestamps,
        }
    }

    /// Records `f` into a fresh command buffer, submits it, waits, and returns
    /// the per-dispatch profile.
    pub fn run<F>(&self, f: F) -> Result<Profile>
    where
        F: FnOnce(&mut Recorder<'_>) -> Result<()>,
    {
        let mut recording = None;
        self.submit_and_wait(|cmd| {
            let mut rec = self.recorder(cmd, true);
            let r = f(&mut rec);
            recording = Some(rec.finish());
            r
        })?;
        recording.map_or(Ok(Profile::default()), |r| r.profile())
    }

    /// One-shot command buffer on nbf's pool: record, submit, wait for a fence.
    pub(crate) fn submit_and_wait<F>(&self, f: F) -> Result<()>
    where
        F: FnOnce(vk::CommandBuffer) -> Result<()>,
    {
        let sh = &self.shared;
        let dev = &sh.device;
        let pool = sh
            .cmd_pool
            .lock()
            .map_err(|_| Error::arg("run", "command pool lock poisoned"))?;
        let ai = vk::CommandBufferAllocateInfo::default()
            .command_pool(*pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(1);
        // SAFETY: pool is ours and externally synchronized by the mutex.
        let cmd = unsafe { dev.allocate_command_buffers(&ai) }
            .map_err(Error::vk("vkAllocateCommandBuffers"))?[0];
        struct Free<'a> {
            dev: &'a ash::Device,
            pool: vk::CommandPool,
            cmd: vk::CommandBuffer,
            fence: vk::Fence,
        }
        impl Drop for Free<'_> {
            fn drop(&mut self) {
                // SAFETY: the work is complete (or was never submitted) when this drops.
                unsafe {
                    self.dev.destroy_fence(self.fence, None);
                    self.dev.free_command_buffers(self.pool, &[self.cmd]);
                }
            }
        }
        let mut guard = Free {
            dev,
            pool: *pool,
            cmd,
            fence: vk::Fence::null(),
        };
        // SAFETY: standard begin/end/submit/wait on objects we own.
        unsafe {
            dev.begin_command_buffer(
                cmd,
                &vk::CommandBufferBeginInfo::default()
                    .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
            )
            .map_err(Error::vk("vkBeginCommandBuffer"))?;
            let r = f(cmd);
            dev.end_command_buffer(cmd)
                .map_err(Error::vk("vkEndCommandBuffer"))?;
            r?;
            guard.fence = dev
                .create_fence(&vk::FenceCreateInfo::default(), None)
                .map_err(Error::vk("vkCreateFence"))?;
            let cmds = [cmd];
            let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
            {
                let q = sh
                    .queue
                    .lock()
                    .map_err(|_| Error::arg("run", "queue lock poisoned"))?;
                dev.queue_submit(*q, &submit, guard.fence)
                    .map_err(Error::vk("vkQueueSubmit"))?;
            }
            dev.wait_for_fences(&[guard.fence], true, u64::MAX)
                .map_err(Error::vk("vkWaitForFences"))?;
        }
        drop(guard);
        Ok(())
    }
}

impl<'a> Recorder<'a> {
    /// The context it records for.
    pub fn context(&self) -> &'a Context {
        self.ctx
    }
    /// The command buffer it records into.
    pub fn command_buffer(&self) -> vk::CommandBuffer {
        self.cmd
    }

    /// Profiled dispatches recorded so far: the index the next one will have
    /// in the [`Profile`], so a caller can attribute a kernel's dispatches
    /// (a layer may be split into several) to the work it asked for.
    pub fn profiled_dispatches(&self) -> usize {
        self.labels.len()
    }

    /// Compute-write -> compute-read/write barrier between two dependent dispatches.
    pub fn compute_barrier(&mut self) {
        let mb = [vk::MemoryBarrier::default()
            .src_access_mask(vk::AccessFlags::SHADER_WRITE)
            .dst_access_mask(vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE)];
        // SAFETY: cmd is in the recording state (caller contract).
        unsafe {
            self.ctx.device().cmd_pipeline_barrier(
                self.cmd,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::DependencyFlags::empty(),
                &mb,
                &[],
                &[],
            )
        };
    }

    /// Compute-write -> transfer-read/write barrier (before a copy or an
    /// update of what a dispatch wrote, or of what it still reads).
    pub fn compute_to_transfer_barrier(&mut self) {
        self.memory_barrier(
            (
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::SHADER_READ,
            ),
            (
                vk::PipelineStageFlags::TRANSFER,
                vk::AccessFlags::TRANSFER_READ | vk::AccessFlags::TRANSFER_WRITE,
            ),
        );
    }

    /// Transfer-write -> compute-read/write barrier (after a copy or an
    /// update, before the dispatches that read it).
    pub fn transfer_to_compute_barrier(&mut self) {
        self.memory_barrier(
            (
                vk::PipelineStageFlags::TRANSFER,
                vk::AccessFlags::TRANSFER_WRITE,
            ),
            (
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE,
            ),
        );
    }

    /// Compute-write -> shader-read barrier towards `dst_stages` (an
    /// engine's own compute or graphics stages that read what nbf wrote,
    /// such as the light term of [`crate::shade::ShaderNet`]).
    pub fn compute_to_shader_read_barrier(&mut self, dst_stages: vk::PipelineStageFlags) {
        self.memory_barrier(
            (
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::AccessFlags::SHADER_WRITE,
            ),
            (dst_stages, vk::AccessFlags::SHADER_READ),
        );
    }

    fn memory_barrier(
        &mut self,
        (src_stage, src_access): (vk::PipelineStageFlags, vk::AccessFlags),
        (dst_stage, dst_access): (vk::PipelineStageFlags, vk::AccessFlags),
    ) {
        let mb = [vk::MemoryBarrier::default()
            .src_access_mask(src_access)
            .dst_access_mask(dst_access)];
        // SAFETY: cmd is in the recording state (caller contract).
        unsafe {
            self.ctx.device().cmd_pipeline_barrier(
                self.cmd,
                src_stage,
                dst_stage,
                vk::DependencyFlags::empty(),
                &mb,
                &[],
                &[],
            )
        };
    }

    /// Records a copy of `bytes` bytes from `src` at `src_offset` to `dst`
    /// at `dst_offset` (a transfer: place the barriers around it). An error
    /// for a range outside either buffer.
    pub fn copy_buffer(
        &mut self,
        (src, src_offset): (&super::Buffer, u64),
        (dst, dst_offset): (&super::Buffer, u64),
        bytes: u64,
    ) -> Result<()> {
        src.range(src_offset, bytes)?;
        dst.range(dst_offset, bytes)?;
        let region = [vk::BufferCopy {
            src_offset,
            dst_offset,
            size: bytes,
        }];
        // SAFETY: both ranges checked inside their buffers; recording state.
        unsafe {
            self.ctx
                .device()
                .cmd_copy_buffer(self.cmd, src.raw(), dst.raw(), &region)
        };
        Ok(())
    }

    /// Records an update of `dst` at `offset` with `data` inside the command
    /// buffer (vkCmdUpdateBuffer: a few numbers, such as a rotation, that the
    /// frame's dispatches read; a transfer: place the barriers around it).
    /// An error for a range outside the buffer, one not a multiple of 4
    /// bytes, or more than 65,536 bytes.
    pub fn update_buffer(&mut self, dst: &super::Buffer, offset: u64, data: &[u8]) -> Result<()> {
        let n = data.len() as u64;
        if n == 0 || !n.is_multiple_of(4) || !offset.is_multiple_of(4) || n > 65536 {
            return Err(Error::arg(
                dst.name(),
                format!(
                    "an update of {n} bytes at {offset}: it takes 4 to 65,536 bytes, 4-aligned"
                ),
            ));
        }
        dst.range(offset, n)?;
        // SAFETY: the range is checked inside the buffer; recording state.
        unsafe {
            self.ctx
                .device()
                .cmd_update_buffer(self.cmd, dst.raw(), offset, data)
        };
        Ok(())
    }

    fn timestamp(&mut self, label: Option<&'static str>) -> Result<()> {
        if !self.profile {
            return Ok(());
        }
        let dev = self.ctx.device();
        if self.next_query.is_multiple_of(QUERIES_PER_POOL) {
            let qi = vk::QueryPoolCreateInfo::default()
                .query_type(vk::QueryType::TIMESTAMP)
                .query_count(QUERIES_PER_POOL);
            // SAFETY: valid create info; reset before first use below.
            let qp = unsafe { dev.create_query_pool(&qi, None) }
                .map_err(Error::vk("vkCreateQueryPool"))?;
            self.query_pools.push(qp);
            // SAFETY: recording state; outside any render pass (compute only).
            unsafe { dev.cmd_reset_query_pool(self.cmd, qp, 0, QUERIES_PER_POOL) };
        }
        let qp = *self.query_pools.last().expect("pushed above");
        let stage = if label.is_some() {
            vk::PipelineStageFlags::TOP_OF_PIPE
        } else {
            vk::PipelineStageFlags::BOTTOM_OF_PIPE
        };
        // SAFETY: query index within the pool, reset above.
        unsafe { dev.cmd_write_timestamp(self.cmd, stage, qp, self.next_query % QUERIES_PER_POOL) };
        self.next_query += 1;
        if let Some(l) = label {
            self.labels.push(l);
        }
        Ok(())
    }

    /// Binds `buffers` (bindings 0..n-1) and `push`, and dispatches `groups`
    /// workgroups, split into several vkCmdDispatchBase calls where a count
    /// exceeds maxComputeWorkGroupCount (the shader sees one global grid).
    /// `label` names the dispatch in the profile.
    pub fn dispatch(
        &mut self,
        pipe: &Pipeline,
        label: &'static str,
        buffers: &[BufferRange],
        push: &[u8],
        groups: [u32; 3],
    ) -> Result<()> {
        let lim = *self.ctx.limits();
        check_arguments(pipe, buffers, push, &lim)?;
        if groups.contains(&0) {
            return Ok(());
        }
        let views = self.texel_views(pipe, buffers)?;
        self.timestamp(Some(label))?;
        self.bind(pipe, buffers, &views, push)?;
        let dev = self.ctx.device();
        // SAFETY: cmd is recording with the pipeline and its bindings bound.
        unsafe { dispatch_within(dev, self.cmd, groups, lim.max_workgroup_count) };
        self.timestamp(None)?;
        Ok(())
    }

    /// A texel view of each texel-buffer binding (null for the others),
    /// destroyed with the Recording.
    fn texel_views(
        &mut self,
        pipe: &Pipeline,
        buffers: &[BufferRange],
    ) -> Result<Vec<[vk::BufferView; 1]>> {
        let dev = self.ctx.device();
        let mut views: Vec<[vk::BufferView; 1]> = Vec::with_capacity(buffers.len());
        for (b, kind) in buffers.iter().zip(pipe.bindings) {
            let mut v = vk::BufferView::null();
            if *kind == Binding::TexelRgba32Uint {
                let vi = vk::BufferViewCreateInfo::default()
                    .buffer(b.buffer)
                    .format(vk::Format::R32G32B32A32_UINT)
                    .offset(b.offset)
                    .range(b.range);
                // SAFETY: valid create info (range and alignment checked by
                // check_arguments); the view is destroyed with the Recording.
                v = unsafe { dev.create_buffer_view(&vi, None) }
                    .map_err(Error::vk("vkCreateBufferView"))?;
                self.views.push(v);
            }
            views.push([v]);
        }
        Ok(views)
    }

    /// Binds the pipeline, its buffers (pushed, or through a pool's set)
    /// and the push constants.
    fn bind(
        &mut self,
        pipe: &Pipeline,
        buffers: &[BufferRange],
        views: &[[vk::BufferView; 1]],
        push: &[u8],
    ) -> Result<()> {
        let infos: Vec<[vk::DescriptorBufferInfo; 1]> = buffers
            .iter()
            .map(|b| {
                [vk::DescriptorBufferInfo::default()
                    .buffer(b.buffer)
                    .offset(b.offset)
                    .range(b.range)]
            })
            .collect();
        let write = |i: usize, set: vk::DescriptorSet| {
            let w = vk::WriteDescriptorSet::default()
                .dst_set(set)
                .dst_binding(i as u32)
                .descriptor_type(pipe.bindings[i].descriptor_type());
            if pipe.bindings[i] == Binding::TexelRgba32Uint {
                w.texel_buffer_view(&views[i])
            } else {
                w.buffer_info(&infos[i])
            }
        };
        let set = if pipe.push_descriptor {
            None
        } else {
            Some(self.allocate_set(pipe)?)
        };
        let dev = self.ctx.device();
        // SAFETY: cmd is recording; the set layout matches the writes
        // (check_arguments checked their count and kinds).
        unsafe {
            dev.cmd_bind_pipeline(self.cmd, vk::PipelineBindPoint::COMPUTE, pipe.pipeline);
            if let Some(set) = set {
                let writes: Vec<_> = (0..buffers.len()).map(|i| write(i, set)).collect();
                dev.update_descriptor_sets(&writes, &[]);
                dev.cmd_bind_descriptor_sets(
                    self.cmd,
                    vk::PipelineBindPoint::COMPUTE,
                    pipe.layout,
                    0,
                    &[set],
                    &[],
                );
            } else {
                let writes: Vec<_> = (0..buffers.len())
                    .map(|i| write(i, vk::DescriptorSet::null()))
                    .collect();
                let pd = self
                    .ctx
                    .shared
                    .push_desc
                    .as_ref()
                    .expect("pipeline made with push descriptors");
                pd.cmd_push_descriptor_set(
                    self.cmd,
                    vk::PipelineBindPoint::COMPUTE,
                    pipe.layout,
                    0,
                    &writes,
                );
            }
            if !push.is_empty() {
                dev.cmd_push_constants(
                    self.cmd,
                    pipe.layout,
                    vk::ShaderStageFlags::COMPUTE,
                    0,
                    push,
                );
            }
        }
        Ok(())
    }

    fn allocate_set(&mut self, pipe: &Pipeline) -> Result<vk::DescriptorSet> {
        let dev = self.ctx.device();
        let layouts = [pipe.set_layout];
        if let Some(&pool) = self.pools.last() {
            let ai = vk::DescriptorSetAllocateInfo::default()
                .descriptor_pool(pool)
                .set_layouts(&layouts);
            // SAFETY: pool is ours, used by this recorder only.
            if let Ok(s) = unsafe { dev.allocate_descriptor_sets(&ai) } {
                return Ok(s[0]);
            }
        }
        let sizes = [
            vk::DescriptorPoolSize {
                ty: vk::DescriptorType::STORAGE_BUFFER,
                descriptor_count: 1024,
            },
            vk::DescriptorPoolSize {
                ty: vk::DescriptorType::UNIFORM_BUFFER,
                descriptor_count: 512,
            },
            vk::DescriptorPoolSize {
                ty: vk::DescriptorType::UNIFORM_TEXEL_BUFFER,
                descriptor_count: 512,
            },
        ];
        let pi = vk::DescriptorPoolCreateInfo::default()
            .max_sets(128)
            .pool_sizes(&sizes);
        // SAFETY: valid create info.
        let pool = unsafe { dev.create_descriptor_pool(&pi, None) }
            .map_err(Error::vk("vkCreateDescriptorPool"))?;
        self.pools.push(pool);
        let ai = vk::DescriptorSetAllocateInfo::default()
            .descriptor_pool(pool)
            .set_layouts(&layouts);
        // SAFETY: fresh pool with room.
        Ok(unsafe { dev.allocate_descriptor_sets(&ai) }
            .map_err(Error::vk("vkAllocateDescriptorSets"))?[0])
    }

    /// Ends this recorder; keep the result until the command buffer completed.
    pub fn finish(mut self) -> Recording {
        Recording {
            shared: self.ctx.shared.clone(),
            pools: std::mem::take(&mut self.pools),
            views: std::mem::take(&mut self.views),
            query_pools: std::mem::take(&mut self.query_pools),
            labels: std::mem::take(&mut self.labels),
        }
    }
}

impl Drop for Recorder<'_> {
    fn drop(&mut self) {
        // Not finished (an error path): the command buffer is never submitted
        // by nbf, but the caller's might be; the objects go with a Recording.
        if !self.pools.is_empty() || !self.query_pools.is_empty() || !self.views.is_empty() {
            let _ = Recording {
                shared: self.ctx.shared.clone(),
                pools: std::mem::take(&mut self.pools),
                views: std::mem::take(&mut self.views),
                query_pools: std::mem::take(&mut self.query_pools),
                labels: Vec::new(),
            };
        }
    }
}

impl Recording {
    /// Reads the timestamps (waits until they are available: call after the
    /// command buffer completed).
    pub fn profile(&self) -> Result<Profile> {
        let mut ticks = Vec::with_capacity(self.labels.len() * 2);
        let n = self.labels.len() as u32 * 2;
        for (i, &qp) in self.query_pools.iter().enumerate() {
            let first = i as u32 * QUERIES_PER_POOL;
            let count = (n - first).min(QUERIES_PER_POOL);
            let mut data = vec![0u64; count as usize];
            // SAFETY: `count` queries written by this recording.
            unsafe {
                self.shared.device.get_query_pool_results(
                    qp,
                    0,
                    &mut data,
                    vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
                )
            }
            .map_err(Error::vk("vkGetQueryPoolResults"))?;
            ticks.extend(data);
        }
        let period = self.shared.caps.timestamp_period_ns as f64;
        Ok(Profile {
            dispatches: self
                .labels
                .iter()
                .enumerate()
                .map(|(i, &label)| Dispatch {
                    label,
                    ns: ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * period,
                })
                .collect(),
        })
    }
}

impl Drop for Recording {
    fn drop(&mut self) {
        // SAFETY: per the contract, the command buffer has completed.
        unsafe {
            for &p in &self.pools {
                self.shared.device.destroy_descriptor_pool(p, None);
            }
            for &q in &self.query_pools {
                self.shared.device.destroy_query_pool(q, None);
            }
            for &v in &self.views {
                self.shared.device.destroy_buffer_view(v, None);
            }
        }
    }
}

/// GPU time of one dispatch.
#[derive(Clone, Debug)]
pub struct Dispatch {
    /// The kernel's name.
    pub label: &'static str,
    /// Device time, ns.
    pub ns: f64,
}

/// Per-dispatch GPU times of one recording, in recording order.
#[derive(Clone, Debug, Default)]
pub struct Profile {
    /// The dispatches in recording order.
    pub dispatches: Vec<Dispatch>,
}

/// Totals for one kernel name.
#[derive(Clone, Debug)]
pub struct KernelSummary {
    /// The kernel's name.
    pub label: &'static str,
    /// Dispatches of it.
    pub count: usize,
    /// Their total time, ns.
    pub total_ns: f64,
    /// The median, ns.
    pub median_ns: f64,
    /// The fastest, ns.
    pub min_ns: f64,
}

impl Profile {
    /// The total of every dispatch, ns.
    pub fn total_ns(&self) -> f64 {
        self.dispatches.iter().map(|d| d.ns).sum()
    }
    /// Appends another profile (e.g. several runs of a benchmark).
    pub fn extend(&mut self, other: Profile) {
        self.dispatches.extend(other.dispatches);
    }
    /// One row per kernel name, in order of first appearance.
    pub fn summary(&self) -> Vec<KernelSummary> {
        let mut order: Vec<&'static str> = Vec::new();
        for d in &self.dispatches {
            if !order.contains(&d.label) {
                order.push(d.label);
            }
        }
        order
            .into_iter()
            .map(|label| {
                let mut v: Vec<f64> = self
                    .dispatches
                    .iter()
                    .filter(|d| d.label == label)
                    .map(|d| d.ns)
                    .collect();
                v.sort_by(f64::total_cmp);
                KernelSummary {
                    label,
                    count: v.len(),
                    total_ns: v.iter().sum(),
                    median_ns: v[v.len() / 2],
                    min_ns: v[0],
                }
            })
            .collect()
    }
}

impl std::fmt::Display for Profile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{:<28} {:>6} {:>12} {:>12} {:>12}",
            "kernel", "count", "total ms", "median ms", "min ms"
        )?;
        for s in self.summary() {
            writeln!(
                f,
                "{:<28} {:>6} {:>12.3} {:>12.3} {:>12.3}",
                s.label,
                s.count,
                s.total_ns * 1e-6,
                s.median_ns * 1e-6,
                s.min_ns * 1e-6
            )?;
        }
        Ok(())
    }
}

/// The buffers and push constants against the kernel's interface and the
/// device's ranges and alignments.
fn check_arguments(
    pipe: &Pipeline,
    buffers: &[BufferRange],
    push: &[u8],
    lim: &Limits,
) -> Result<()> {
    if buffers.len() != pipe.bindings.len() {
        return Err(Error::arg(
            pipe.name,
            format!(
                "{} buffers given, the kernel has {} bindings",
                buffers.len(),
                pipe.bindings.len()
            ),
        ));
    }
    if push.len() != pipe.push_size as usize {
        return Err(Error::arg(
            pipe.name,
            format!(
                "{} push-constant bytes given, the kernel takes {}",
                push.len(),
                pipe.push_size
            ),
        ));
    }
    for (i, (b, kind)) in buffers.iter().zip(pipe.bindings).enumerate() {
        check_binding(pipe.name, i, b, *kind, lim)?;
    }
    Ok(())
}

/// One binding's range and offset against the device's limits for its kind.
fn check_binding(
    name: &'static str,
    i: usize,
    b: &BufferRange,
    kind: Binding,
    lim: &Limits,
) -> Result<()> {
    let (max, max_name, align, align_name) = match kind {
        Binding::Storage => (
            lim.max_storage_buffer_range,
            "maxStorageBufferRange",
            lim.min_storage_buffer_offset_alignment,
            "minStorageBufferOffsetAlignment",
        ),
        Binding::Uniform => (
            lim.max_uniform_buffer_range,
            "maxUniformBufferRange",
            lim.min_uniform_buffer_offset_alignment,
            "minUniformBufferOffsetAlignment",
        ),
        Binding::TexelRgba32Uint => (
            lim.max_texel_buffer_elements * 16,
            "maxTexelBufferElements (x16 bytes)",
            lim.min_texel_buffer_offset_alignment,
            "minTexelBufferOffsetAlignment",
        ),
    };
    if kind == Binding::TexelRgba32Uint && !b.range.is_multiple_of(16) {
        return Err(Error::arg(
            name,
            format!(
                "binding {i}: a texel-buffer range of {} bytes is not whole texels",
                b.range
            ),
        ));
    }
    if b.range > max {
        return Err(Error::Limit {
            what: format!("kernel {name} binding {i} ({} bytes)", b.range),
            limit_name: max_name,
            limit: max,
        });
    }
    if !b.offset.is_multiple_of(align.max(1)) {
        return Err(Error::arg(
            name,
            format!(
                "binding {i} offset {} is not a multiple of {align_name} ({align})",
                b.offset
            ),
        ));
    }
    Ok(())
}

/// Records `groups` workgroups as dispatches of at most `max` per
/// dimension (vkCmdDispatchBase for all but the first), one global grid.
///
/// # Safety
/// `cmd` is recording, with a compute pipeline and its bindings bound.
unsafe fn dispatch_within(
    dev: &ash::Device,
    cmd: vk::CommandBuffer,
    groups: [u32; 3],
    max: [u32; 3],
) {
    let mut z = 0;
    while z < groups[2] {
        let nz = (groups[2] - z).min(max[2]);
        let mut y = 0;
        while y < groups[1] {
            let ny = (groups[1] - y).min(max[1]);
            let mut x = 0;
            while x < groups[0] {
                let nx = (groups[0] - x).min(max[0]);
                // SAFETY: as the function's contract.
                unsafe {
                    if (x, y, z) == (0, 0, 0) {
                        dev.cmd_dispatch(cmd, nx, ny, nz);
                    } else {
                        dev.cmd_dispatch_base(cmd, x, y, z, nx, ny, nz);
                    }
                }
                x += nx;
            }
            y += ny;
        }
        z += nz;
    }
}
