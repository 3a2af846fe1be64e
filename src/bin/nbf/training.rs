//! The training commands' glue (feature `train`): datasets, the stages of
//! `nbf train`, `nbf eval`.

use std::path::Path;
use std::time::Instant;

use nbf::nn::{NetSpec, WeightsDtype};
use nbf::train::data::{DatasetOptions, apply_light_norm, load_kind, write_dataset};
use nbf::train::trainer::{App, TrainOptions, train_product};
use nbf::vk::{Context, ContextOptions};

#[allow(clippy::too_many_arguments)]
pub fn dataset(
    opts: &ContextOptions,
    out: &Path,
    lights: usize,
    transport: usize,
    seed: u64,
    n: usize,
    validation: bool,
    envmaps: &Path,
    palette: &str,
) -> anyhow::Result<()> {
    let palette = nbf::train::data::Palette::parse(palette)
        .ok_or_else(|| anyhow::anyhow!("--palette {palette}: not full or soft"))?;
    let ctx = Context::new(opts)?;
    let bunny_path = Path::new("data/meshes/bunny.obj");
    let bunny = if bunny_path.exists() {
        Some(nbf::scene::Mesh::load(bunny_path)?.0)
    } else {
        None
    };
    let t0 = Instant::now();
    let o = DatasetOptions {
        dir: out.to_path_buf(),
        n,
        lights,
        transports: transport,
        seed,
        validation,
        envmaps: envmaps.exists().then(|| envmaps.to_path_buf()),
        bunny,
        palette,
    };
    if o.envmaps.is_none() {
        eprintln!(
            "warning: {} not found: procedural lights only (run scripts/fetch-data.sh)",
            envmaps.display()
        );
    }
    let hash = write_dataset(&ctx, &o, |what, done, all| {
        eprintln!("  {what}: {done}/{all}");
    })?;
    println!(
        "wrote {lights} lights and {transport} transport maps ({n}x{n}) to {} in {:.1} s; manifest fnv1a {hash}",
        out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub fn train(
    data: &Path,
    val: &Path,
    out: &Path,
    head: &str,
    t: TrainOptionsCli,
    quiet: bool,
) -> anyhow::Result<()> {
    let o = t.options(out)?;
    let spec = NetSpec::default();
    let (head, kinds, name, head_spec) = match head {
        "dpi" => (App::Dpi, &["transport"][..], "dpi", &spec.dpi),
        "tpi" => (App::Tpi, &["visibility", "brdf"][..], "tpi", &spec.tpi),
        _ => anyhow::bail!("--head {head:?}: use dpi or tpi"),
    };
    let norm = t.light_norm.unwrap_or(nbf::nn::LightNorm::PerChannel);
    let (mut lights, per_pixel) = load_maps(data, None, kinds, spec.encoder.map_size)?;
    let (mut vl, vpp) = load_maps(val, None, kinds, spec.encoder.map_size)?;
    apply_light_norm(&mut lights, norm);
    apply_light_norm(&mut vl, norm);
    let pp: Vec<&[_]> = per_pixel.iter().map(|v| &v[..]).collect();
    let vp: Vec<&[_]> = vpp.iter().map(|v| &v[..]).collect();
    println!(
        "training {name}: {} lights x {} pixels ({}), validating on {} samples; {} steps of {} x {} maps ({:?} pairs)",
        lights.len(),
        pp[0].len(),
        kinds.join(" + "),
        vp.iter().map(|v| v.len()).fold(vl.len(), usize::min),
        o.steps,
        o.batch,
        o.batch,
        o.pairs
    );
    run_training(
        &spec, head, name, head_spec, data, &lights, &pp, &vl, &vp, &o, norm, quiet,
    )
}

/// Trains `head` (resuming from OUT's checkpoint) and writes the weights,
/// manifest and curves into OUT; `data` names the training data in the manifest.
#[allow(clippy::too_many_arguments)]
fn run_training(
    spec: &NetSpec,
    head: App,
    name: &str,
    head_spec: &nbf::nn::MlpSpec,
    data: &Path,
    lights: &[nbf::sphere::octahedral::SphericalMap],
    pp: &[&[nbf::sphere::octahedral::SphericalMap]],
    vl: &[nbf::sphere::octahedral::SphericalMap],
    vp: &[&[nbf::sphere::octahedral::SphericalMap]],
    o: &TrainOptions,
    norm: nbf::nn::LightNorm,
    quiet: bool,
) -> anyhow::Result<()> {
    let (out, steps, batch, lr, seed) = (&o.out, o.steps, o.batch, o.lr, o.seed);
    std::fs::create_dir_all(out)?;
    let curve = out.join("curve.csv");
    if !curve.exists() {
        std::fs::write(&curve, "step,loss,l_ed,l_dpi,val_dpi\n")?;
    }
    let mut csv = std::fs::OpenOptions::new().append(true).open(&curve)?;
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(steps as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} train [{bar:30}] {pos}/{len} {msg} ETA {eta}",
        )?
        .progress_chars("=> "),
    );
    let t0 = Instant::now();
    let mut first_step = None;
    let (m, log, step) = train_product(spec, head, (lights, pp), (vl, vp), o, |p| {
        use std::io::Write;
        let s0 = *first_step.get_or_insert(p.step);
        let rate = (p.step - s0 + 1) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(p.step as u64);
        bar.set_message(format!(
            "loss {:.4} (ED {:.4}, DPI {:.4}) {rate:.2} steps/s",
            p.loss, p.l_ed, p.l_dpi
        ));
        let _ = writeln!(
            csv,
            "{},{},{},{},{}",
            p.step, p.loss, p.l_ed, p.l_dpi, p.val_dpi
        );
        if p.val_dpi.is_finite() {
            bar.println(format!(
                "step {}: validation DPI relative error {:.4} ({rate:.2} steps/s)",
                p.step, p.val_dpi
            ));
        }
    })?;
    bar.finish_and_clear();
    drop(csv);
    let points = nbf::train::curve::read_csv(&curve)?;
    nbf::train::curve::plot(&points, &out.join("curve.png"))?;
    // The fp16 weights the kernels read, and fp32 masters in fp32/ (to
    // fine-tune from without the checkpoint).
    std::fs::create_dir_all(out.join("fp32"))?;
    let (enc, dec, net) = (m.encoder.export()?, m.decoder.export()?, m.net.export()?);
    for (dir, dtype) in [
        (out.to_path_buf(), WeightsDtype::F16),
        (out.join("fp32"), WeightsDtype::F32),
    ] {
        enc.save_encoder(&dir.join("encoder.safetensors"), &spec.encoder, dtype, norm)?;
        dec.save(
            &dir.join("decoder.safetensors"),
            "decoder",
            &spec.decoder,
            dtype,
        )?;
        net.save(
            &dir.join(format!("{name}.safetensors")),
            name,
            head_spec,
            dtype,
        )?;
    }
    // The last logged losses (of this run, or from curve.csv when the
    // checkpoint was already at `steps`), and the validation error now.
    let last = log
        .last()
        .copied()
        .or_else(|| points.iter().rev().find(|p| p.step == step).copied())
        .unwrap_or(nbf::train::trainer::LogPoint {
            step,
            ..Default::default()
        });
    // Validated at the last step already (every checkpoint step is): reuse it.
    let val_last = match log.last() {
        Some(p) if p.step == step && p.val_dpi.is_finite() => p.val_dpi,
        _ => nbf::train::trainer::validate(&m, vl, vp, &candle_core::Device::Cpu)?,
    };
    let manifest = format!(
        "{{\"netspec\":\"{:016x}\",\"light_norm\":\"{}\",\"data\":\"{}\",\"steps\":{},\"batch\":{batch},\"lr\":{lr},\"seed\":{seed},\"final_loss\":{},\"final_l_ed\":{},\"final_l_dpi\":{},\"val_dpi_rel_error\":{}}}\n",
        fnv(format!("{spec:?}").as_bytes()),
        norm.as_str(),
        data.display(),
        last.step,
        json_num(last.loss),
        json_num(last.l_ed),
        json_num(last.l_dpi),
        json_num(val_last)
    );
    std::fs::write(out.join("manifest.json"), manifest)?;
    println!(
        "trained to step {} in {:.0} s: loss {:.4}, validation DPI error {val_last:.4}; weights in {}",
        last.step,
        t0.elapsed().as_secs_f64(),
        last.loss,
        out.display()
    );
    Ok(())
}

/// The weights file of `name`: from the heads folder when it has one, else RUN's.
fn head_file(run: &Path, heads: Option<&Path>, name: &str) -> Option<std::path::PathBuf> {
    let f = format!("{name}.safetensors");
    heads
        .map(|h| h.join(&f))
        .filter(|p| p.exists())
        .or_else(|| Some(run.join(&f)).filter(|p| p.exists()))
}

pub fn eval(
    opts: &ContextOptions,
    run: &Path,
    val: &Path,
    sg_maps: usize,
    heads: Option<&Path>,
    view: (&str, u32),
    ship: Option<&Path>,
) -> anyhow::Result<()> {
    use nbf::kernels::transport::MapKind;
    use nbf::nn::{ConvWeights, MlpWeights};
    use nbf::train::{
        TrainConvNet, TrainMlp, eval,
        trainer::{App, ProductModel},
    };
    let spec = NetSpec::default();
    let dev = candle_core::Device::Cpu;
    let t0 = Instant::now();
    let dpi_file = head_file(run, heads, "dpi")
        .ok_or_else(|| anyhow::anyhow!("{}: no dpi.safetensors", run.display()))?;
    let (encoder, norm) =
        ConvWeights::load_encoder(&run.join("encoder.safetensors"), &spec.encoder)?;
    let m = ProductModel {
        spec: spec.clone(),
        head: App::Dpi,
        encoder: TrainConvNet::from_weights(&spec.encoder, &encoder, &dev)?,
        decoder: TrainConvNet::from_weights(
            &spec.decoder,
            &ConvWeights::load(&run.join("decoder.safetensors"), "decoder", &spec.decoder)?,
            &dev,
        )?,
        net: TrainMlp::from_weights(
            &spec.dpi,
            &MlpWeights::load(&dpi_file, "dpi", &spec.dpi)?,
            &dev,
        )?,
    };
    let load_head = |name: &str, hs: &nbf::nn::MlpSpec| -> anyhow::Result<Option<TrainMlp>> {
        match head_file(run, heads, name) {
            Some(p) => Ok(Some(TrainMlp::from_weights(
                hs,
                &MlpWeights::load(&p, name, hs)?,
                &dev,
            )?)),
            None => Ok(None),
        }
    };
    let tpi = load_head("tpi", &spec.tpi)?;
    let rotation = load_head("rotation", &spec.rotation)?;
    let mut vl = load_kind(val, "light")?;
    apply_light_norm(&mut vl, norm);
    let vt = load_kind(val, "transport")?;
    let vv = load_kind(val, "visibility")?;
    let vb = load_kind(val, "brdf")?;
    let ctx = Context::new(opts)?;
    let scene = nbf::scene::Scene::open(view.0)?;
    let (index, transport) = nbf::train::data::view_maps(
        &ctx,
        &scene,
        view.1,
        view.1,
        spec.encoder.map_size,
        MapKind::Transport,
    )?;
    let sv = eval::ShadedView {
        width: view.1 as usize,
        height: view.1 as usize,
        index,
        transport,
    };
    let mut t = format!(
        "weights: {} (encoder, decoder), {} (DPI){}{}; held-out data {}; shaded view {} at {}x{}\n\n",
        run.display(),
        dpi_file.display(),
        tpi.as_ref().map_or(String::new(), |_| ", TPI".into()),
        rotation
            .as_ref()
            .map_or(String::new(), |_| ", rotation".into()),
        val.display(),
        scene.name,
        view.1,
        view.1
    );
    t += &eval::evaluate(
        &m,
        eval::Heads {
            tpi: tpi.as_ref(),
            rotation: rotation.as_ref(),
        },
        &eval::HeldOut {
            lights: &vl,
            transport: &vt,
            visibility: &vv,
            brdf: &vb,
            view: Some(&sv),
        },
        &eval::EvalOptions {
            sg_maps,
            ..Default::default()
        },
    )?;
    print!("{t}");
    println!("(evaluated in {:.0} s)", t0.elapsed().as_secs_f64());
    std::fs::write(run.join("eval.md"), &t)?;
    if let Some(dir) = ship {
        let (rl, rt) = nbf::train::data::regression_set(&ctx, spec.encoder.map_size, norm)?;
        let reg = nbf::train::trainer::validate(&m, &rl, &[&rt[..]], &dev)?;
        // The TPI and rotation guards, when those heads ship.
        let mut extra = String::new();
        if let Some(net) = &tpi {
            let [tl, tv, tb] =
                nbf::train::data::regression_tpi_set(&ctx, spec.encoder.map_size, norm)?;
            let mt = ProductModel {
                spec: spec.clone(),
                head: App::Tpi,
                encoder: m.encoder.clone(),
                decoder: m.decoder.clone(),
                net: net.clone(),
            };
            let e = nbf::train::trainer::validate(&mt, &tl, &[&tv[..], &tb[..]], &dev)?;
            extra += &format!(",\"regression_tpi_rel_error\":{e}");
        }
        if let Some(net) = &rotation {
            let e = nbf::train::trainer::rotation_error(&m.encoder, net, &rl)?;
            extra += &format!(",\"regression_rotation_latent_l1\":{e}");
        }
        std::fs::create_dir_all(dir)?;
        let mut files = vec![
            (run.join("encoder.safetensors"), "encoder"),
            (run.join("decoder.safetensors"), "decoder"),
            (dpi_file.clone(), "dpi"),
        ];
        for name in ["tpi", "rotation"] {
            if let Some(p) = head_file(run, heads, name) {
                files.push((p, name));
            }
        }
        let mut heads_json = Vec::new();
        std::fs::create_dir_all(dir.join("fp32"))?;
        for (src, name) in &files {
            let dst = dir.join(format!("{name}.safetensors"));
            let tmp = dst.with_extension("tmp");
            std::fs::copy(src, &tmp).map_err(|e| anyhow::anyhow!("{}: {e}", src.display()))?;
            std::fs::rename(&tmp, &dst)?;
            // The fp32 master beside it, when the stage wrote one; else
            // from the stage's checkpoint (fp32 parameters).
            let master = src
                .with_file_name("fp32")
                .join(format!("{name}.safetensors"));
            let dst = dir.join("fp32").join(format!("{name}.safetensors"));
            if master.exists() {
                let tmp = dst.with_extension("tmp");
                std::fs::copy(&master, &tmp)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", master.display()))?;
                std::fs::rename(&tmp, &dst)?;
            } else {
                master_from_checkpoint(&spec, src, name, &dst)?;
            }
            // The second stage's manifest, when the file came from one.
            let hm = src.with_file_name(format!("{name}-manifest.json"));
            if let Ok(j) = std::fs::read_to_string(&hm) {
                heads_json.push(format!("\"{name}\":{}", j.trim()));
            }
        }
        let run_manifest = std::fs::read_to_string(run.join("manifest.json"))?;
        // The training data's manifest, named by the run's manifest ("data":"DIR").
        let data_dir = run_manifest
            .split("\"data\":\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap_or("");
        let data_manifest = std::fs::read(Path::new(data_dir).join("manifest.json"))
            .map_err(|e| anyhow::anyhow!("{data_dir}/manifest.json: {e}"))?;
        let manifest = format!(
            "{{\"run\":{},\"heads\":{{{}}},\"data_manifest_fnv1a\":\"{:016x}\",\"regression_dpi_rel_error\":{reg}{extra},\"eval\":{:?}}}\n",
            run_manifest.trim(),
            heads_json.join(","),
            fnv(&data_manifest),
            t
        );
        let mp = dir.join("manifest.json");
        std::fs::write(mp.with_extension("tmp"), manifest)?;
        std::fs::rename(mp.with_extension("tmp"), &mp)?;
        println!(
            "shipped {} to {} (regression-set DPI error {reg:.5})",
            files.iter().map(|f| f.1).collect::<Vec<_>>().join(", "),
            dir.display()
        );
    }
    Ok(())
}

/// Writes the fp32 master of network `name` to `dst` from the
/// checkpoint of the stage that wrote `src` (NAME-checkpoint.safetensors
/// beside it for a second-stage head, else the joint stage's
/// checkpoint.safetensors); nothing when there is none.
fn master_from_checkpoint(
    spec: &NetSpec,
    src: &Path,
    name: &str,
    dst: &Path,
) -> anyhow::Result<()> {
    use nbf::nn::{ConvWeights, MlpWeights};
    use nbf::train::dense::DenseTrainer;
    use nbf::train::joint::JointTrainer;
    let dir = src.parent().unwrap_or(Path::new("."));
    let f32 = WeightsDtype::F32;
    let mlp_spec = match name {
        "dpi" => Some(&spec.dpi),
        "tpi" => Some(&spec.tpi),
        "rotation" => Some(&spec.rotation),
        _ => None,
    };
    let own = dir.join(format!("{name}-checkpoint.safetensors"));
    if let (Some(ms), true) = (mlp_spec, own.exists()) {
        let mut t = DenseTrainer::from_weights(ms, &MlpWeights::random(ms, 0), 0.0)?;
        t.load(&own)
            .map_err(|e| anyhow::anyhow!("{}: {e}", own.display()))?;
        t.export().save(dst, name, ms, f32)?;
        return Ok(());
    }
    let joint = dir.join("checkpoint.safetensors");
    if !joint.exists() {
        return Ok(());
    }
    let mut t = JointTrainer::from_weights(
        spec,
        App::Dpi,
        &ConvWeights::random(&spec.encoder, 0),
        &ConvWeights::random(&spec.decoder, 0),
        &MlpWeights::random(&spec.dpi, 0),
        0.0,
    )?;
    t.load(&joint)
        .map_err(|e| anyhow::anyhow!("{}: {e}", joint.display()))?;
    match name {
        "encoder" => {
            let norm = nbf::nn::encoder_light_norm(&std::fs::read(src)?, src)?;
            t.encoder
                .export()
                .save_encoder(dst, &spec.encoder, f32, norm)?
        }
        "decoder" => t.decoder.export().save(dst, name, &spec.decoder, f32)?,
        "dpi" => t.net.export().save(dst, name, &spec.dpi, f32)?,
        _ => {}
    }
    Ok(())
}

/// A JSON number, or null for NaN/Inf (which JSON cannot hold).
fn json_num(v: f32) -> String {
    if v.is_finite() {
        v.to_string()
    } else {
        "null".into()
    }
}

pub fn train_rotation_cli(
    data: &Path,
    val: &Path,
    out: &Path,
    encoder: Option<&Path>,
    t: TrainOptionsCli,
    quiet: bool,
) -> anyhow::Result<()> {
    let spec = NetSpec::default();
    let enc_path = encoder.ok_or_else(|| {
        anyhow::anyhow!("--head rotation needs --encoder RUN/encoder.safetensors")
    })?;
    let (enc, norm) = nbf::nn::ConvWeights::load_encoder(enc_path, &spec.encoder)?;
    let norm = t.check_light_norm(norm, enc_path)?;
    let (mut lights, mut vl) = (load_kind(data, "light")?, load_kind(val, "light")?);
    apply_light_norm(&mut lights, norm);
    apply_light_norm(&mut vl, norm);
    println!(
        "training rotation on {} lights (encoder {})",
        lights.len(),
        enc_path.display()
    );
    let o = t.options(out)?;
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(t.steps as u64)
    };
    let (net, log, step) =
        nbf::train::trainer::train_rotation(&spec, &enc, &lights, &vl, &o, |p| {
            bar.set_position(p.step as u64);
            bar.set_message(format!("latent L1 {:.4}", p.loss));
            if p.val_dpi.is_finite() {
                bar.println(format!(
                    "step {}: validation latent L1 {:.4}",
                    p.step, p.val_dpi
                ));
            }
        })?;
    bar.finish_and_clear();
    std::fs::create_dir_all(out.join("fp32"))?;
    let w = net.export()?;
    for (dir, dtype) in [
        (out.to_path_buf(), WeightsDtype::F16),
        (out.join("fp32"), WeightsDtype::F32),
    ] {
        w.save(
            &dir.join("rotation.safetensors"),
            "rotation",
            &spec.rotation,
            dtype,
        )?;
    }
    let val = log
        .iter()
        .rev()
        .find(|p| p.val_dpi.is_finite())
        .map_or(f32::NAN, |p| p.val_dpi);
    std::fs::write(
        out.join("rotation-manifest.json"),
        format!(
            "{{\"encoder\":\"{}\",\"steps\":{step},\"val_latent_l1\":{}}}\n",
            enc_path.display(),
            json_num(val)
        ),
    )?;
    println!(
        "trained rotation to step {step}: validation latent L1 {val:.4}; weights in {}",
        out.display()
    );
    Ok(())
}

/// The light maps of `dir` (and of `extra`) and its per-pixel maps of
/// `kinds`, refused when a kind is missing or a map is not `n`×`n`.
#[allow(clippy::type_complexity)]
fn load_maps(
    dir: &Path,
    extra: Option<&Path>,
    kinds: &[&str],
    n: usize,
) -> anyhow::Result<(
    Vec<nbf::sphere::octahedral::SphericalMap>,
    Vec<Vec<nbf::sphere::octahedral::SphericalMap>>,
)> {
    let mut lights = load_kind(dir, "light")?;
    if let Some(e) = extra {
        let more = load_kind(e, "light")?;
        if more.is_empty() {
            anyhow::bail!("{}: no light shards", e.display());
        }
        lights.extend(more);
    }
    let pp: Vec<_> = kinds
        .iter()
        .map(|k| load_kind(dir, k))
        .collect::<Result<_, _>>()?;
    for (what, m) in std::iter::once(("light", &lights)).chain(kinds.iter().copied().zip(&pp)) {
        if m.is_empty() {
            anyhow::bail!("{}: no {what} shards", dir.display());
        }
        if let Some(x) = m.iter().find(|x| x.n != n) {
            anyhow::bail!(
                "{}: {what} maps of {1}x{1}, the networks take {2}x{2}",
                dir.display(),
                x.n,
                n
            );
        }
    }
    Ok((lights, pp))
}

/// The second stage: the DPI/TPI head alone on a fixed encoder's latents (see
/// `train::latent`); writes OUT/NAME.safetensors, OUT/NAME-manifest.json and
/// OUT/NAME-curve.{csv,png}.
#[allow(clippy::too_many_arguments)]
pub fn train_latent(
    data: &Path,
    extra_lights: Option<&Path>,
    val: &Path,
    out: &Path,
    encoder: &Path,
    init: Option<&Path>,
    head: &str,
    t: TrainOptionsCli,
    quiet: bool,
) -> anyhow::Result<()> {
    use nbf::train::TrainConvNet;
    use nbf::train::latent::{LatentData, train_head};
    let o = t.options(out)?;
    let spec = NetSpec::default();
    let (kinds, name, head_spec) = match head {
        "dpi" => (&["transport"][..], "dpi", &spec.dpi),
        "tpi" => (&["visibility", "brdf"][..], "tpi", &spec.tpi),
        _ => anyhow::bail!("--head {head:?}: use dpi, tpi or rotation"),
    };
    let dev = candle_core::Device::Cpu;
    let (enc_w, norm) = nbf::nn::ConvWeights::load_encoder(encoder, &spec.encoder)?;
    let norm = t.check_light_norm(norm, encoder)?;
    let enc = TrainConvNet::from_weights(&spec.encoder, &enc_w, &dev)?;
    let init_w = match init {
        Some(p) => nbf::nn::MlpWeights::load(p, name, head_spec)?,
        None => nbf::nn::MlpWeights::random(head_spec, o.seed),
    };
    let t0 = Instant::now();
    let load = |dir: &Path, extra: Option<&Path>, mixes: usize| -> anyhow::Result<LatentData> {
        let (mut lights, pp) = load_maps(dir, extra, kinds, spec.encoder.map_size)?;
        apply_light_norm(&mut lights, norm);
        let refs: Vec<&[_]> = pp.iter().map(|v| &v[..]).collect();
        Ok(LatentData::new(
            &enc, &lights, &refs, mixes, o.seed, norm, &dev,
        )?)
    };
    let train = load(data, extra_lights, t.mixes)?;
    let vald = load(val, None, 0)?;
    println!(
        "training {name} on the latents of {} (fixed): {} lights x {} pixels ({}), validating on all {} x {} pairs; encoded in {:.0} s",
        encoder.display(),
        train.n_lights,
        train.n_pixels,
        kinds.join(" + "),
        vald.n_lights,
        vald.n_pixels,
        t0.elapsed().as_secs_f64()
    );
    std::fs::create_dir_all(out)?;
    let curve = out.join(format!("{name}-curve.csv"));
    if !curve.exists() {
        std::fs::write(&curve, "step,loss,l_ed,l_dpi,val_dpi\n")?;
    }
    let mut csv = std::fs::OpenOptions::new().append(true).open(&curve)?;
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(o.steps as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} train [{bar:30}] {pos}/{len} {msg} ETA {eta}",
        )?
        .progress_chars("=> "),
    );
    let t1 = Instant::now();
    let mut first_step = None;
    let loss = nbf::train::model::HeadLoss::parse(&t.loss)
        .ok_or_else(|| anyhow::anyhow!("--loss {:?}: use relative or shared", t.loss))?;
    let (net, log, step) = train_head(name, head_spec, &init_w, &train, &vald, &o, loss, |p| {
        use std::io::Write;
        let s0 = *first_step.get_or_insert(p.step);
        let rate = (p.step - s0 + 1) as f64 / t1.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(p.step as u64);
        bar.set_message(format!("rel. error {:.4} {rate:.1} steps/s", p.loss));
        let _ = writeln!(csv, "{},{},,{},{}", p.step, p.loss, p.l_dpi, p.val_dpi);
        if p.val_dpi.is_finite() {
            bar.println(format!(
                "step {}: validation {name} relative error {:.4} ({rate:.1} steps/s)",
                p.step, p.val_dpi
            ));
        }
    })?;
    bar.finish_and_clear();
    drop(csv);
    let points = nbf::train::curve::read_csv(&curve)?;
    nbf::train::curve::plot(&points, &out.join(format!("{name}-curve.png")))?;
    std::fs::create_dir_all(out.join("fp32"))?;
    let w = net.export()?;
    for (dir, dtype) in [
        (out.to_path_buf(), WeightsDtype::F16),
        (out.join("fp32"), WeightsDtype::F32),
    ] {
        w.save(
            &dir.join(format!("{name}.safetensors")),
            name,
            head_spec,
            dtype,
        )?;
    }
    let val_last = match log.last() {
        Some(p) if p.step == step && p.val_dpi.is_finite() => p.val_dpi,
        _ => vald.error(&net)?,
    };
    let last_loss = log.last().map_or(f32::NAN, |p| p.loss);
    std::fs::write(
        out.join(format!("{name}-manifest.json")),
        format!(
            "{{\"encoder\":\"{}\",\"encoder_fnv1a\":\"{:016x}\",\"init\":\"{}\",\"data\":\"{}\",\"extra_lights\":\"{}\",\"lights\":{},\"mixes\":{},\"pixels\":{},\"steps\":{step},\"batch\":{},\"lr\":{},\"seed\":{},\"loss\":\"{}\",\"final_loss\":{},\"val_rel_error\":{}}}\n",
            encoder.display(),
            fnv(&std::fs::read(encoder)?),
            init.map_or("he".into(), |p| p.display().to_string()),
            data.display(),
            extra_lights.map_or(String::new(), |p| p.display().to_string()),
            train.n_lights - train.mixes.len(),
            train.mixes.len(),
            train.n_pixels,
            o.batch,
            o.lr,
            o.seed,
            loss.name(),
            json_num(last_loss),
            json_num(val_last)
        ),
    )?;
    println!(
        "trained {name} to step {step} in {:.0} s: validation relative error {val_last:.4} (all pairs); weights in {}",
        t1.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

use nbf::hash::fnv1a_of as fnv;

pub struct TrainOptionsCli {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    pub every: usize,
    pub pairs: String,
    pub mixes: usize,
    pub loss: String,
    pub light_norm: Option<nbf::nn::LightNorm>,
}

impl TrainOptionsCli {
    /// The light rule of a stage on a fixed encoder: the encoder file's
    /// (`norm`), and an error when --light-norm names another.
    fn check_light_norm(
        &self,
        norm: nbf::nn::LightNorm,
        encoder: &std::path::Path,
    ) -> anyhow::Result<nbf::nn::LightNorm> {
        if let Some(asked) = self.light_norm.filter(|&a| a != norm) {
            anyhow::bail!(
                "--light-norm {}: {} was trained on the {} rule",
                asked.as_str(),
                encoder.display(),
                norm.as_str()
            );
        }
        Ok(norm)
    }

    fn options(&self, out: &std::path::Path) -> anyhow::Result<nbf::train::trainer::TrainOptions> {
        use nbf::train::trainer::Pairs;
        Ok(nbf::train::trainer::TrainOptions {
            steps: self.steps,
            batch: self.batch,
            lr: self.lr,
            seed: self.seed,
            every: self.every.max(1),
            out: out.to_path_buf(),
            pairs: match self.pairs.as_str() {
                "all" => Pairs::All,
                "diagonal" => Pairs::Diagonal,
                p => anyhow::bail!("--pairs {p:?}: use all or diagonal"),
            },
        })
    }
}
