//! A small, independent BioVision Hierarchy reader for the tests: it parses
//! any channel order the file declares and computes joint positions by
//! applying each joint's rotation channels in their file order
//! (`R = R_c1 · R_c2 · R_c3`), the BVH convention. The stylize layer will own
//! the project's real BVH reader; this one only checks what synth writes.

pub struct BvhJoint {
    pub name: String,
    pub parent: Option<usize>,
    pub offset: [f64; 3],
    pub channels: Vec<String>,
}

pub struct Bvh {
    pub joints: Vec<BvhJoint>,
    pub frame_time: f64,
    pub frames: Vec<Vec<f64>>,
}

type M3 = [[f64; 3]; 3];

fn mul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn apply(a: &M3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| (0..3).map(|k| a[i][k] * v[k]).sum())
}

fn axis_rotation(axis: char, deg: f64) -> M3 {
    let (s, c) = deg.to_radians().sin_cos();
    match axis {
        'X' => [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
        'Y' => [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        'Z' => [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        _ => unreachable!(),
    }
}

pub fn parse(text: &str) -> Result<Bvh, String> {
    let mut tok = text.split_whitespace().peekable();
    let mut next = |what: &str| {
        tok.next()
            .ok_or_else(|| format!("end of file, expected {what}"))
    };
    if next("HIERARCHY")? != "HIERARCHY" {
        return Err("no HIERARCHY".into());
    }
    let mut joints: Vec<BvhJoint> = Vec::new();
    let mut stack: Vec<Option<usize>> = Vec::new(); // joint of each open brace (None = End Site)
    let mut pending: Option<(String, bool)> = None;
    loop {
        let t = next("a hierarchy keyword")?;
        match t {
            "ROOT" | "JOINT" => pending = Some((next("a joint name")?.to_string(), false)),
            "End" => {
                if next("Site")? != "Site" {
                    return Err("End without Site".into());
                }
                pending = Some((String::new(), true));
            }
            "{" => {
                let (name, end) = pending.take().ok_or("brace without a joint")?;
                if end {
                    stack.push(None);
                } else {
                    let parent = stack.iter().rev().flatten().next().copied();
                    joints.push(BvhJoint {
                        name,
                        parent,
                        offset: [0.0; 3],
                        channels: vec![],
                    });
                    stack.push(Some(joints.len() - 1));
                }
            }
            "}" => {
                stack.pop().ok_or("unbalanced braces")?;
            }
            "OFFSET" => {
                let mut o = [0.0; 3];
                for c in &mut o {
                    *c = next("an offset")?
                        .parse()
                        .map_err(|e| format!("offset: {e}"))?;
                }
                if let Some(Some(j)) = stack.last() {
                    joints[*j].offset = o;
                }
            }
            "CHANNELS" => {
                let n: usize = next("a channel count")?
                    .parse()
                    .map_err(|e| format!("{e}"))?;
                let j = stack
                    .last()
                    .copied()
                    .flatten()
                    .ok_or("channels outside a joint")?;
                for _ in 0..n {
                    joints[j].channels.push(next("a channel")?.to_string());
                }
            }
            "MOTION" => break,
            other => return Err(format!("unexpected {other:?}")),
        }
    }
    if !stack.is_empty() {
        return Err("unbalanced braces before MOTION".into());
    }
    if next("Frames:")? != "Frames:" {
        return Err("no Frames:".into());
    }
    let n: usize = next("a frame count")?.parse().map_err(|e| format!("{e}"))?;
    if (next("Frame")?, next("Time:")?) != ("Frame", "Time:") {
        return Err("no Frame Time:".into());
    }
    let frame_time: f64 = next("a frame time")?.parse().map_err(|e| format!("{e}"))?;
    let per_frame: usize = joints.iter().map(|j| j.channels.len()).sum();
    let mut frames = Vec::with_capacity(n);
    for f in 0..n {
        let mut v = Vec::with_capacity(per_frame);
        for _ in 0..per_frame {
            v.push(
                next(&format!("frame {f} values"))?
                    .parse::<f64>()
                    .map_err(|e| format!("{e}"))?,
            );
        }
        frames.push(v);
    }
    if tok.next().is_some() {
        return Err("values after the last frame".into());
    }
    Ok(Bvh {
        joints,
        frame_time,
        frames,
    })
}

impl Bvh {
    /// World positions of every joint at frame `f`.
    pub fn joint_positions(&self, f: usize) -> Vec<[f64; 3]> {
        let values = &self.frames[f];
        let mut k = 0;
        let mut rot: Vec<M3> = Vec::new();
        let mut pos: Vec<[f64; 3]> = Vec::new();
        for j in &self.joints {
            let mut r: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            let mut t = j.offset;
            for c in &j.channels {
                let v = values[k];
                k += 1;
                let axis = c.chars().next().unwrap();
                if c.ends_with("position") {
                    t[(axis as u8 - b'X') as usize] += v;
                } else {
                    r = mul(&r, &axis_rotation(axis, v));
                }
            }
            match j.parent {
                None => {
                    rot.push(r);
                    pos.push(t);
                }
                Some(p) => {
                    let o = apply(&rot[p], t);
                    pos.push([pos[p][0] + o[0], pos[p][1] + o[1], pos[p][2] + o[2]]);
                    rot.push(mul(&rot[p], &r));
                }
            }
        }
        pos
    }
}
