//! Every file the driver writes, in one place. Each write is atomic (grainpress-io), so an
//! output folder never holds a half-written file.

use std::path::{Path, PathBuf};

use anyhow::Result;
use grainpress_core::Vec3;
use grainpress_io::write_atomic;
use grainpress_model::{ContactState, Other};
use grainpress_stats::Distribution;

/// An output folder.
#[derive(Debug, Clone)]
pub struct OutputDir {
    dir: PathBuf,
}

/// One row of `steps.csv`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepRow {
    /// Load step (0 is the deposited bed).
    pub step: usize,
    /// Relative density of the bed in the die.
    pub rho: f64,
    /// Punch height above the floor (m).
    pub punch_height_m: f64,
    /// Total normal force on the punch (N).
    pub punch_force_n: f64,
    /// Total normal force on the floor (N).
    pub bottom_force_n: f64,
    /// Sum of radial contact forces on the die wall (N).
    pub die_wall_force_n: f64,
    /// Punch force over the die cross-section (Pa).
    pub punch_pressure_pa: f64,
    /// Die-wall force over the wetted wall area (Pa).
    pub die_wall_pressure_pa: f64,
    /// Floor force over the die cross-section (Pa).
    pub bottom_pressure_pa: f64,
    /// Mean coordination number, all particles.
    pub z_mech: f64,
    /// Mean coordination number without rattlers.
    pub z_nonrattler: f64,
    /// Fraction of particles that are rattlers.
    pub rattler_fraction: f64,
    /// Particle-particle contacts carrying force.
    pub n_contacts_pp: usize,
    /// Particle-wall contacts carrying force.
    pub n_contacts_wall: usize,
    /// Contacts with the punch.
    pub n_contacts_punch: usize,
    /// Contacts with the die wall.
    pub n_contacts_die: usize,
    /// Contacts with the floor.
    pub n_contacts_bottom: usize,
    /// Largest particle force imbalance over the mean contact force.
    pub max_imbalance_rel: f64,
    /// Whether the relative tolerance set the imbalance the step's solve accepted (false
    /// where the absolute floor did: below the jamming onset, where the mean contact force
    /// is at round-off level; also in rows of checkpoints older than the column).
    #[serde(default)]
    pub relative_tolerance_governs: bool,
    /// |punch − bottom| over the punch force.
    pub punch_bottom_mismatch_rel: f64,
    /// Newton iterations spent on the step (all sub-steps).
    pub newton_iters: usize,
    /// Sub-steps after cut-backs (1 when the step went in one).
    pub substeps: usize,
    /// Whether the step reached the tolerance.
    pub converged: bool,
    /// Wall time of the step (s).
    pub wall_s: f64,
    /// FIRE relaxation iterations spent on the step (all sub-steps).
    pub relax_iters: usize,
}

/// One row of `unconverged.csv`: a sphere and its net force where a step gave up.
#[derive(Debug, Clone, Default, serde::Serialize)]
struct UnconvergedRow {
    x: f64,
    y: f64,
    z: f64,
    r: f64,
    fx: f64,
    fy: f64,
    fz: f64,
    f: f64,
}

impl OutputDir {
    /// Creates (if needed) the folder.
    pub fn create(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create output folder {}: {e}", dir.display()))?;
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    /// Path of a file in the folder.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Writes rows as CSV with a header, which a table without rows gets too (the columns
    /// of `T::default()`).
    pub fn write_csv<T: serde::Serialize + Default>(&self, name: &str, rows: &[T]) -> Result<()> {
        write_atomic(&self.path(name), |w| {
            if rows.is_empty() {
                let mut c = csv::Writer::from_writer(Vec::new());
                c.serialize(T::default()).map_err(std::io::Error::other)?;
                let text = c
                    .into_inner()
                    .map_err(|e| std::io::Error::other(e.to_string()))?;
                let header = text.split(|&b| b == b'\n').next().unwrap_or_default();
                w.write_all(header)?;
                return w.write_all(b"\n");
            }
            let mut c = csv::Writer::from_writer(w);
            for r in rows {
                c.serialize(r).map_err(std::io::Error::other)?;
            }
            c.flush()
        })?;
        Ok(())
    }

    /// Writes JSON.
    pub fn write_json<T: serde::Serialize>(&self, name: &str, v: &T) -> Result<()> {
        grainpress_io::write_json(&self.path(name), v)?;
        Ok(())
    }

    /// Writes the positions where a load step gave up, with each particle's net force there
    /// (x, y, z, r, fx, fy, fz, |f|). A run-away state with non-finite values is not written
    /// (no NaN in an output), and the log says so.
    pub fn write_unconverged(
        &self,
        name: &str,
        centers: &[Vec3],
        radii: &[f64],
        imbalance: &[Vec3],
    ) -> Result<()> {
        let finite = centers
            .iter()
            .chain(imbalance)
            .all(|v| v.iter().all(|x| x.is_finite()));
        if !finite {
            tracing::warn!("the stopped step's state is not finite; {name} not written");
            return Ok(());
        }
        let rows: Vec<UnconvergedRow> = centers
            .iter()
            .zip(radii)
            .zip(imbalance)
            .map(|((c, &r), f)| UnconvergedRow {
                x: c.x,
                y: c.y,
                z: c.z,
                r,
                fx: f.x,
                fy: f.y,
                fz: f.z,
                f: f.norm(),
            })
            .collect();
        self.write_csv(name, &rows)
    }

    /// Writes `distributions.csv`: one row per histogram bin, moments repeated per row.
    pub fn write_distributions(
        &self,
        name: &str,
        dists: &[(usize, Vec<Distribution>)],
    ) -> Result<()> {
        write_atomic(&self.path(name), |w| {
            writeln!(
                w,
                "step,name,count,mean,std,skewness,kurtosis,bin_lo,bin_hi,density"
            )?;
            for (step, ds) in dists {
                for d in ds {
                    for (b, p) in d.density.iter().enumerate() {
                        let lo = b as f64 * d.bin_width;
                        writeln!(
                            w,
                            "{step},{},{},{:e},{:e},{:e},{:e},{lo:e},{:e},{p:e}",
                            d.name,
                            d.count,
                            d.mean,
                            d.std,
                            d.skewness,
                            d.kurtosis,
                            lo + d.bin_width
                        )?;
                    }
                }
            }
            Ok(())
        })?;
        Ok(())
    }

    /// Writes the contacts of a state: i, j (or the wall name), force, radius, overlap, gamma.
    pub fn write_contacts(
        &self,
        name: &str,
        walls: &[&str],
        contacts: &[ContactState],
    ) -> Result<()> {
        write_atomic(&self.path(name), |w| {
            writeln!(w, "i,j,kind,force_n,contact_radius_m,overlap_m,gamma_m")?;
            for c in contacts {
                let (j, kind) = match c.other {
                    Other::Particle(j) => (j.to_string(), "pp"),
                    Other::Wall(k) => (walls[k as usize].to_string(), "wall"),
                };
                writeln!(
                    w,
                    "{},{j},{kind},{:e},{:e},{:e},{:e}",
                    c.i, c.force, c.radius, c.overlap, c.gamma
                )?;
            }
            Ok(())
        })?;
        Ok(())
    }
}

/// The ParaView files of one load step, in `vtk/` (VTK XML PolyData, binary):
/// - `particles_<step>.vtp`: the sphere centres as vertices, with `radius` (m), `contacts`
///   (force-carrying contacts, walls included) and `force_sum` (the summed normal forces on
///   the sphere, N); glyph them as spheres scaled by `radius`;
/// - `contacts_<step>.vtp`: each force-carrying particle pair as a line between the centres,
///   with `force` (N), `contact_radius` (m), `overlap` (m) and `gamma` (m), the force network.
///
/// ParaView opens each series as one time series (files named by step).
pub fn vtk_step_names(step: usize) -> [String; 2] {
    [
        format!("vtk/particles_{step:04}.vtp"),
        format!("vtk/contacts_{step:04}.vtp"),
    ]
}

impl OutputDir {
    /// Writes the [`vtk_step_names`] files of `step`: the contacts whose force exceeds
    /// `floor` (newtons) are the force-carrying ones.
    pub fn write_vtk_step(
        &self,
        step: usize,
        centers: &[Vec3],
        radii: &[f64],
        contacts: &[ContactState],
        floor: f64,
    ) -> Result<()> {
        use vtkio::model::{
            Attribute, Attributes, ByteOrder, DataSet, PolyDataPiece, Version, VertexNumbers, Vtk,
        };
        let loaded: Vec<&ContactState> = contacts.iter().filter(|c| c.force > floor).collect();
        let n = centers.len();
        let mut count = vec![0u32; n];
        let mut force_sum = vec![0.0f64; n];
        for c in &loaded {
            count[c.i as usize] += 1;
            force_sum[c.i as usize] += c.force;
            if let Other::Particle(j) = c.other {
                count[j as usize] += 1;
                force_sum[j as usize] += c.force;
            }
        }
        let points: Vec<f64> = centers.iter().flat_map(|x| [x.x, x.y, x.z]).collect();
        let file = |title: &str, piece: PolyDataPiece| Vtk {
            version: Version::new_xml(1, 0),
            title: title.to_string(),
            byte_order: ByteOrder::LittleEndian,
            data: DataSet::inline(piece),
            file_path: None,
        };
        let particles = file(
            &format!("grainpress spheres, load step {step}"),
            PolyDataPiece {
                points: points.clone().into(),
                verts: Some(VertexNumbers::XML {
                    connectivity: (0..n as u64).collect(),
                    offsets: (1..=n as u64).collect(),
                }),
                data: Attributes {
                    point: vec![
                        Attribute::scalars("radius", 1).with_data(radii.to_vec()),
                        Attribute::scalars("contacts", 1).with_data(count),
                        Attribute::scalars("force_sum", 1).with_data(force_sum),
                    ],
                    cell: vec![],
                },
                ..Default::default()
            },
        );
        let pairs: Vec<&&ContactState> = loaded
            .iter()
            .filter(|c| matches!(c.other, Other::Particle(_)))
            .collect();
        let connectivity: Vec<u64> = pairs
            .iter()
            .flat_map(|c| match c.other {
                Other::Particle(j) => [u64::from(c.i), u64::from(j)],
                Other::Wall(_) => unreachable!("particle pairs only"),
            })
            .collect();
        let cell = |name: &str, f: fn(&ContactState) -> f64| {
            Attribute::scalars(name, 1).with_data(pairs.iter().map(|c| f(c)).collect::<Vec<f64>>())
        };
        let network = file(
            &format!("grainpress force network, load step {step}"),
            PolyDataPiece {
                points: points.into(),
                lines: Some(VertexNumbers::XML {
                    connectivity,
                    offsets: (1..=pairs.len() as u64).map(|k| 2 * k).collect(),
                }),
                data: Attributes {
                    point: vec![],
                    cell: vec![
                        cell("force", |c| c.force),
                        cell("contact_radius", |c| c.radius),
                        cell("overlap", |c| c.overlap),
                        cell("gamma", |c| c.gamma),
                    ],
                },
                ..Default::default()
            },
        );
        let [p, c] = vtk_step_names(step);
        for (name, vtk) in [(p, particles), (c, network)] {
            write_atomic(&self.path(&name), |w| {
                vtk.write_xml(w)
                    .map_err(|e| std::io::Error::other(e.to_string()))
            })?;
        }
        Ok(())
    }
}

/// Peak resident memory of this process in bytes (Linux; 0 where unknown).
pub fn peak_rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|kb| kb.parse::<u64>().ok())
            })
        })
        .map_or(0, |kb| kb * 1024)
}
