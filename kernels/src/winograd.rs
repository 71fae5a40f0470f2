//! 3x3 stride-1 convolution with one pixel of padding by Winograd's minimal filtering
//! F(2x2, 3x3) (Lavin and Gray, 2016): each 2x2 output tile is 16 multiplies per channel pair
//! instead of 36, as 16 GEMMs over tiles. The plain im2col path of [`crate::conv`] is the
//! reference it is checked against.
//!
//! With `d` a 4x4 input tile, `g` a 3x3 filter and
//! `B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1]`, `G = [1 0 0; .5 .5 .5; .5 -.5 .5; 0 0 1]`,
//! `A^T = [1 1 1 0; 0 1 -1 -1]`, the output tile is `A^T [(G g G^T) .* (B^T d B)] A`. The
//! elementwise product summed over channels is, for each of the 16 positions, one
//! `filters x channels` by `channels x tiles` product. Tiles are taken in blocks of
//! [`TILE_BLOCK`] so that the workspace stays small and in cache whatever the image size.

use crate::gemm::{gemm, MatView};
use crate::im2col::ConvGeometry;
use crate::narrow::{self, NarrowMatrix};
use crate::packed::{self, Epilogue, PackedMatrix, Rhs};
use crate::Par;
use rayon::prelude::*;

/// Tiles transformed and multiplied together.
pub const TILE_BLOCK: usize = 256;

/// Whether the geometry is the one this path computes: 3x3, stride 1, padding 1.
pub fn applies(g: &ConvGeometry) -> bool {
    g.kernel == 3 && g.stride == 1 && g.pad == 1 && g.is_valid()
}

/// Values of the transformed weights of `filters` filters over `channels` channels.
pub fn weights_len(filters: usize, channels: usize) -> usize {
    16 * filters * channels
}

/// The workspace [`forward`] needs: one block of transformed input and of products.
pub fn workspace_len(g: &ConvGeometry, filters: usize) -> usize {
    16 * (g.channels + filters) * TILE_BLOCK.min(tiles(g).0 * tiles(g).1)
}

/// Tile rows and columns of an image.
fn tiles(g: &ConvGeometry) -> (usize, usize) {
    (g.height.div_ceil(2), g.width.div_ceil(2))
}

/// `u = G g G^T` of every filter and channel, as 16 row-major `filters x channels` matrices.
/// `weights`: `[filters][channels][3][3]`; `u`: [`weights_len`].
pub fn transform_weights(weights: &[f32], filters: usize, channels: usize, u: &mut [f32]) {
    debug_assert_eq!(weights.len(), filters * channels * 9, "weights length");
    debug_assert_eq!(
        u.len(),
        weights_len(filters, channels),
        "transformed length"
    );
    let plane = filters * channels;
    for (fc, g) in weights.chunks_exact(9).enumerate() {
        // t = G g (4x3), then u = t G^T (4x4).
        let mut t = [[0.0f32; 3]; 4];
        for j in 0..3 {
            let (a, b, c) = (g[j], g[3 + j], g[6 + j]);
            t[0][j] = a;
            t[1][j] = 0.5 * (a + b + c);
            t[2][j] = 0.5 * (a - b + c);
            t[3][j] = c;
        }
        for (i, row) in t.iter().enumerate() {
            let [a, b, c] = *row;
            let out = [a, 0.5 * (a + b + c), 0.5 * (a - b + c), c];
            for (j, v) in out.into_iter().enumerate() {
                u[(i * 4 + j) * plane + fc] = v;
            }
        }
    }
}

/// Tiles one of [`forward`]'s products multiplies at most, for an image of `height x width`:
/// the columns of its B.
pub fn tiles_per_product(height: usize, width: usize) -> usize {
    (height.div_ceil(2) * width.div_ceil(2)).min(TILE_BLOCK)
}

/// Transformed weights as [`forward`] reads them: the 16 `filters x channels` matrices of
/// [`transform_weights`], packed once for the product that suits the images' tile count
/// where the CPU has our kernels (so that inference reads them as one stream and never
/// copies them), else kept as they are.
#[derive(Debug, Clone, Default)]
pub struct TransformedWeights {
    filters: usize,
    channels: usize,
    matrices: Matrices,
}

/// The 16 matrices, in the layout of the product that multiplies them.
#[derive(Debug, Clone)]
enum Matrices {
    /// Row-major, for faer's product: a CPU without AVX-512F.
    Plain(Vec<f32>),
    /// For [`crate::packed`]'s product.
    Packed(Vec<PackedMatrix>),
    /// For [`crate::narrow`]'s product: images of few tiles.
    Narrow(Vec<NarrowMatrix>),
}

impl Default for Matrices {
    fn default() -> Self {
        Matrices::Plain(Vec::new())
    }
}

/// Which of the [`Matrices`] layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layout {
    Plain,
    Packed,
    Narrow,
}

impl Layout {
    /// The fastest on this CPU for products of `tiles` columns.
    fn for_tiles(tiles: usize) -> Self {
        if narrow::pays(tiles) {
            Layout::Narrow
        } else if packed::available() {
            Layout::Packed
        } else {
            Layout::Plain
        }
    }
}

impl TransformedWeights {
    /// Transforms `weights` (`[filters][channels][3][3]`) for products of `tiles` columns
    /// ([`tiles_per_product`]).
    pub fn new(weights: &[f32], filters: usize, channels: usize, tiles: usize) -> Self {
        let mut u = Self::default();
        u.update(weights, filters, channels, tiles);
        u
    }

    /// Transforms `weights` anew into this value for products of `tiles` columns, reusing
    /// its matrices' allocations where their layout stays.
    pub fn update(&mut self, weights: &[f32], filters: usize, channels: usize, tiles: usize) {
        self.update_with(weights, filters, channels, Layout::for_tiles(tiles));
    }

    /// Whether these weights are in the layout that suits products of `tiles` columns.
    pub fn suits(&self, tiles: usize) -> bool {
        self.layout() == Layout::for_tiles(tiles)
    }

    fn layout(&self) -> Layout {
        match self.matrices {
            Matrices::Plain(_) => Layout::Plain,
            Matrices::Packed(_) => Layout::Packed,
            Matrices::Narrow(_) => Layout::Narrow,
        }
    }

    fn update_with(&mut self, weights: &[f32], filters: usize, channels: usize, layout: Layout) {
        self.filters = filters;
        self.channels = channels;
        let (mut plain, packed, narrow) = match std::mem::take(&mut self.matrices) {
            Matrices::Plain(plain) => (plain, Vec::new(), Vec::new()),
            Matrices::Packed(packed) => (Vec::new(), packed, Vec::new()),
            Matrices::Narrow(narrow) => (Vec::new(), Vec::new(), narrow),
        };
        plain.resize(weights_len(filters, channels), 0.0);
        transform_weights(weights, filters, channels, &mut plain);
        let plane = filters * channels;
        let u = |xi: usize| MatView::dense(&plain[xi * plane..][..plane], filters, channels);
        self.matrices = match layout {
            Layout::Plain => Matrices::Plain(plain),
            Layout::Packed => Matrices::Packed(repack_all(packed, u, PackedMatrix::repack)),
            Layout::Narrow => Matrices::Narrow(repack_all(narrow, u, NarrowMatrix::repack)),
        };
    }

    /// `m = u[ξ] v` (`filters x channels` by `channels x tiles`), on this thread.
    fn multiply(&self, xi: usize, v: MatView, m: &mut [f32], ldm: usize) {
        match &self.matrices {
            Matrices::Packed(all) => packed::gemm_packed(
                Par::Seq,
                &all[xi],
                Rhs::View(v),
                m,
                ldm,
                Epilogue::plain(false),
            ),
            Matrices::Narrow(all) => narrow::gemm(&all[xi], v, m, ldm),
            Matrices::Plain(plain) => {
                let plane = self.filters * self.channels;
                let u_xi = MatView::dense(
                    &plain[xi * plane..(xi + 1) * plane],
                    self.filters,
                    self.channels,
                );
                gemm(Par::Seq, u_xi, v, m, ldm, false);
            }
        }
    }
}

/// `all` made 16 matrices, the ξ-th repacked from `u(ξ)`, keeping the allocations it has.
fn repack_all<'a, T: Default>(
    mut all: Vec<T>,
    u: impl Fn(usize) -> MatView<'a>,
    repack: fn(&mut T, MatView),
) -> Vec<T> {
    all.resize_with(16, T::default);
    for (xi, matrix) in all.iter_mut().enumerate() {
        repack(matrix, u(xi));
    }
    all
}

crate::simd_dispatch! {
/// `v = B^T d B` of the tiles `first..first + count` of one channel `x_c` (`height x width`),
/// into `v[ξ * stride + t]` for the 16 positions ξ.
fn transform_input(
    x_c: &[f32],
    g: &ConvGeometry,
    first: usize,
    count: usize,
    v: &mut [f32],
    stride: usize,
) {
    let (_, tile_cols) = tiles(g);
    let (h, w) = (g.height as isize, g.width as isize);
    for t in 0..count {
        let (ti, tj) = ((first + t) / tile_cols, (first + t) % tile_cols);
        let (top, left) = (2 * ti as isize - 1, 2 * tj as isize - 1);
        let mut d = [[0.0f32; 4]; 4];
        for (r, row) in d.iter_mut().enumerate() {
            let y = top + r as isize;
            if !(0..h).contains(&y) {
                continue;
            }
            let line = &x_c[(y * w) as usize..((y + 1) * w) as usize];
            for (c, value) in row.iter_mut().enumerate() {
                let x = left + c as isize;
                if (0..w).contains(&x) {
                    *value = line[x as usize];
                }
            }
        }
        // s = B^T d (rows), then v = s B (columns).
        let mut s = [[0.0f32; 4]; 4];
        for j in 0..4 {
            s[0][j] = d[0][j] - d[2][j];
            s[1][j] = d[1][j] + d[2][j];
            s[2][j] = d[2][j] - d[1][j];
            s[3][j] = d[1][j] - d[3][j];
        }
        for (i, row) in s.iter().enumerate() {
            let out = [
                row[0] - row[2],
                row[1] + row[2],
                row[2] - row[1],
                row[1] - row[3],
            ];
            for (j, value) in out.into_iter().enumerate() {
                v[(i * 4 + j) * stride + t] = value;
            }
        }
    }
}

}

crate::simd_dispatch! {
/// `y = A^T m A + bias` of the tiles `first..first + count` of one filter, from
/// `m[ξ * stride + t]`, into its output plane `y_f` (`height x width`), dropping the outputs
/// of tiles that hang over the bottom or right edge.
#[allow(clippy::too_many_arguments)]
fn transform_output(
    m: &[f32],
    stride: usize,
    g: &ConvGeometry,
    first: usize,
    count: usize,
    bias: f32,
    y_f: &mut [f32],
) {
    let (_, tile_cols) = tiles(g);
    let (h, w) = (g.height, g.width);
    for t in 0..count {
        let (ti, tj) = ((first + t) / tile_cols, (first + t) % tile_cols);
        let at = |i: usize, j: usize| m[(i * 4 + j) * stride + t];
        // s = A^T m (2x4), then y = s A (2x2).
        let s: [[f32; 4]; 2] = [
            std::array::from_fn(|j| at(0, j) + at(1, j) + at(2, j)),
            std::array::from_fn(|j| at(1, j) - at(2, j) - at(3, j)),
        ];
        for (r, row) in s.iter().enumerate() {
            let y = 2 * ti + r;
            if y >= h {
                continue;
            }
            let out = [row[0] + row[1] + row[2], row[1] - row[2] - row[3]];
            for (c, value) in out.into_iter().enumerate() {
                let x = 2 * tj + c;
                if x < w {
                    y_f[y * w + x] = value + bias;
                }
            }
        }
    }
}
}

/// `y = w * x + bias` for `batch` images, with `u` the [`TransformedWeights`] of `w`. `x`:
/// `[batch][g.channels][g.height][g.width]`; `y`: `[batch][filters][g.height][g.width]`;
/// `workspace`: at least [`workspace_len`]. Transforms run in parallel over channels and
/// filters and the 16 products in parallel with each other, each on one thread, so the result
/// does not depend on the thread count.
#[allow(clippy::too_many_arguments)]
pub fn forward(
    par: Par,
    g: &ConvGeometry,
    batch: usize,
    filters: usize,
    x: &[f32],
    u: &TransformedWeights,
    bias: Option<&[f32]>,
    y: &mut [f32],
    workspace: &mut [f32],
) {
    debug_assert!(applies(g), "{g:?}");
    debug_assert_eq!(x.len(), batch * g.input_len(), "input length");
    debug_assert_eq!(
        (u.filters, u.channels),
        (filters, g.channels),
        "weights shape"
    );
    debug_assert_eq!(
        y.len(),
        batch * filters * g.height * g.width,
        "output length"
    );
    debug_assert!(
        workspace.len() >= workspace_len(g, filters),
        "workspace length"
    );
    let c = g.channels;
    let plane = g.height * g.width;
    let (tile_rows, tile_cols) = tiles(g);
    let all_tiles = tile_rows * tile_cols;
    let parallel = par.degree() > 1;
    for (x_b, y_b) in x.chunks(c * plane).zip(y.chunks_mut(filters * plane)) {
        for first in (0..all_tiles).step_by(TILE_BLOCK) {
            let count = TILE_BLOCK.min(all_tiles - first);
            let (v, rest) = workspace.split_at_mut(16 * c * count);
            let m = &mut rest[..16 * filters * count];
            // v[channel][ξ][tile], so that each channel's transform writes its own run.
            let input = |(ch, v_c): (usize, &mut [f32])| {
                let x_c = &x_b[ch * plane..(ch + 1) * plane];
                transform_input(x_c, g, first, count, v_c, count)
            };
            if parallel {
                v.par_chunks_mut(16 * count).enumerate().for_each(input);
            } else {
                v.chunks_mut(16 * count).enumerate().for_each(input);
            }
            // m[ξ][filter][tile] = u[ξ] (filters x channels) v[.][ξ][.] (channels x tiles).
            // With threads, the 16 products are 16 tasks, one thread each: a free thread takes
            // the next, and there is no wait for all threads within each product.
            let v = &*v;
            let multiply = |(xi, m_xi): (usize, &mut [f32])| {
                let v_xi = MatView::row_major(&v[xi * count..], c, count, 16 * count);
                u.multiply(xi, v_xi, m_xi, count);
            };
            if parallel {
                m.par_chunks_mut(filters * count)
                    .enumerate()
                    .for_each(multiply);
            } else {
                m.chunks_mut(filters * count).enumerate().for_each(multiply);
            }
            let m = &*m;
            let output = |(f, y_f): (usize, &mut [f32])| {
                let b = bias.map_or(0.0, |b| b[f]);
                transform_output(&m[f * count..], filters * count, g, first, count, b, y_f)
            };
            if parallel {
                y_b.par_chunks_mut(plane).enumerate().for_each(output);
            } else {
                y_b.chunks_mut(plane).enumerate().for_each(output);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::reference;
    use crate::testing::*;
    use proptest::prelude::*;

    fn check(
        channels: usize,
        height: usize,
        width: usize,
        batch: usize,
        filters: usize,
        seed: u64,
    ) {
        let g = ConvGeometry {
            channels,
            height,
            width,
            kernel: 3,
            stride: 1,
            pad: 1,
        };
        assert!(applies(&g));
        let x = random(batch * g.input_len(), seed);
        let w = random(filters * channels * 9, seed + 1);
        let bias = random(filters, seed + 2);
        let mut want = vec![0.0f64; batch * filters * height * width];
        reference::forward(
            &g,
            batch,
            filters,
            &to_f64(&x),
            &to_f64(&w),
            Some(&to_f64(&bias)),
            &mut want,
        );
        let want: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        let mut layouts = vec![Layout::Plain];
        if packed::available() {
            layouts.extend([Layout::Packed, Layout::Narrow]);
        }
        let all: Vec<TransformedWeights> = layouts
            .into_iter()
            .map(|layout| {
                let mut u = TransformedWeights::default();
                u.update_with(&w, filters, channels, layout);
                assert_eq!(u.layout(), layout);
                u
            })
            .collect();
        // The transform's error grows with the terms summed, like the direct path's.
        let tol = 1e-5 * ((9 * channels) as f32).sqrt().max(1.0);
        for (par, u) in pars()
            .into_iter()
            .flat_map(|p| all.iter().map(move |u| (p, u)))
        {
            let mut ws = vec![f32::NAN; workspace_len(&g, filters)];
            let mut y = vec![f32::NAN; want.len()];
            forward(par, &g, batch, filters, &x, u, Some(&bias), &mut y, &mut ws);
            let err = max_rel_err(&y, &want);
            let what = format!("{g:?} b{batch} f{filters} {par:?} {:?}", u.layout());
            assert!(err < tol, "{what}: error {err}");
            let mut y_nobias = vec![f32::NAN; want.len()];
            forward(par, &g, batch, filters, &x, u, None, &mut y_nobias, &mut ws);
            let plane = height * width;
            let shifted: Vec<f32> = y_nobias
                .iter()
                .enumerate()
                .map(|(i, v)| v + bias[(i / plane) % filters])
                .collect();
            assert!(max_rel_err(&shifted, &want) < tol, "without bias {what}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn matches_the_direct_convolution(
            channels in prop::sample::select(vec![1usize, 3, 17, 64]),
            height in 1usize..12,
            width in 1usize..12,
            batch in 1usize..3,
            filters in prop::sample::select(vec![1usize, 2, 5, 16]),
            seed in 0u64..1000,
        ) {
            check(channels, height, width, batch, filters, seed);
        }
    }

    #[test]
    fn several_tile_blocks_and_a_ragged_last_one() {
        // 23 x 45 pixels: 12 x 23 = 276 tiles, one full block of 256 and one of 20, with odd
        // sizes so the last tile row and column hang over the edge.
        const { assert!(12 * 23 > TILE_BLOCK) };
        check(5, 23, 45, 2, 7, 9);
    }

    #[test]
    fn transformed_weights_of_a_delta_filter_pass_the_input_through() {
        // The centre tap alone: the output is the input.
        let mut w = vec![0.0f32; 9];
        w[4] = 1.0;
        let u = TransformedWeights::new(&w, 1, 1, tiles_per_product(5, 3));
        let g = ConvGeometry {
            channels: 1,
            height: 5,
            width: 3,
            kernel: 3,
            stride: 1,
            pad: 1,
        };
        let x = random(15, 3);
        let mut y = vec![0.0; 15];
        let mut ws = vec![0.0; workspace_len(&g, 1)];
        forward(Par::Seq, &g, 1, 1, &x, &u, None, &mut y, &mut ws);
        assert!(max_rel_err(&y, &x) < 1e-6);
        assert!(!applies(&ConvGeometry { stride: 2, ..g }));
        assert!(!applies(&ConvGeometry {
            kernel: 1,
            pad: 0,
            ..g
        }));
    }

    #[test]
    fn the_layout_follows_the_tile_count() {
        let w = random(4 * 3 * 9, 1);
        let mut u = TransformedWeights::new(&w, 4, 3, 14);
        if packed::available() {
            // A 13x4 image's 14 tiles take the narrow product, a 52x16 image's 208 the packed.
            assert_eq!(u.layout(), Layout::Narrow);
            assert!(u.suits(tiles_per_product(4, 13)) && !u.suits(tiles_per_product(16, 52)));
            u.update(&w, 4, 3, 208);
            assert_eq!(u.layout(), Layout::Packed);
            assert!(u.suits(TILE_BLOCK));
        } else {
            assert_eq!(u.layout(), Layout::Plain);
            assert!(u.suits(208));
        }
        assert_eq!(tiles_per_product(1000, 1000), TILE_BLOCK);
        assert_eq!(tiles_per_product(5, 3), 6);
    }
}
