//! 3x3 stride-1 convolution with one pixel of padding by Winograd's minimal filtering
//! F(m_y x m_x, 3x3) (Lavin and Gray, 2016), for output tiles of 1x2, 2x2 and 4x4
//! ([`Variant`]): each `m_y x m_x` output tile takes `(m_y + 2)(m_x + 2)` multiplies per
//! channel pair instead of `9 m_y m_x`, as that many GEMMs over tiles. The plain im2col path
//! of [`crate::conv`] is the reference it is checked against.
//!
//! With `d` an `α_y x α_x` input tile (`α = m + 2`), `g` a 3x3 filter and along each axis the
//! matrices `B^T` (`α x α`), `G` (`α x 3`) and `A^T` (`m x α`) of F(m, 3) (Lavin and Gray's;
//! F(1, 3)'s are the identity and a sum), the output tile is
//! `A_y^T [(G_y g G_x^T) .* (B_y^T d B_x)] A_x`. The elementwise product summed over channels
//! is, for each of the `α_y α_x` positions ξ, one `filters x channels` by `channels x tiles`
//! product. Tiles are taken in blocks of [`TILE_BLOCK`] so that the workspace stays bounded
//! whatever the image size. The transforms run along rows of tiles with the tiles in the
//! vector lanes: each input row is split once into its `m_x` phases (pixels `m_x t + q`),
//! after which every term of `B_y^T d B_x` is a contiguous run over the row's tiles, and the
//! output the other way round.

use crate::gemm::{gemm, MatView};
use crate::im2col::ConvGeometry;
use crate::narrow::{self, NarrowMatrix};
use crate::packed::{self, Epilogue, PackedMatrix, Rhs};
use crate::{AllocError, Par};
use std::cell::RefCell;

/// Tiles transformed and multiplied together.
pub const TILE_BLOCK: usize = 256;

/// Which of Winograd's algorithms: the rows and columns of its output tile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Variant {
    /// F(1x2, 3x3): Winograd along rows only, 3x4 input tiles, 12 multiplies for 2 outputs
    /// (1.5x fewer than direct), transformed weights 4/3 the size of the direct ones.
    F1x2,
    /// F(2x2, 3x3): 4x4 input tiles, 16 multiplies for 4 outputs (2.25x fewer than direct),
    /// transformed weights 16/9 the size of the direct ones.
    #[default]
    F2x2,
    /// F(4x4, 3x3): 6x6 input tiles, 36 multiplies for 16 outputs (4x fewer), transformed
    /// weights 4x the direct ones, and a little more rounding.
    F4x4,
}

impl Variant {
    /// Rows and columns of the output tile, `(m_y, m_x)`.
    pub fn output_tile(self) -> (usize, usize) {
        match self {
            Variant::F1x2 => (1, 2),
            Variant::F2x2 => (2, 2),
            Variant::F4x4 => (4, 4),
        }
    }

    /// Rows and columns of the input tile, `(m_y + 2, m_x + 2)`.
    pub fn input_tile(self) -> (usize, usize) {
        let (rows, cols) = self.output_tile();
        (rows + 2, cols + 2)
    }

    /// Products per block of tiles: the input tile's values.
    pub fn positions(self) -> usize {
        let (rows, cols) = self.input_tile();
        rows * cols
    }

    /// The one that suits an image of `height x width`: F(4x4) where the image has tiles
    /// enough to feed its 36 products; F(2x2) on the small deep images, whose layers stream
    /// their weights from memory and where F(4x4)'s would be 2.25x as large; and F(1x2) on the
    /// smallest, where F(2x2)'s products would have too few tiles to keep the multiplies busy
    /// while its weights stream, and F(1x2)'s are 3/4 of its bytes for twice the tiles.
    pub fn for_image(height: usize, width: usize) -> Self {
        if height.div_ceil(4) * width.div_ceil(4) >= F4X4_MIN_TILES {
            Variant::F4x4
        } else if height.div_ceil(2) * width.div_ceil(2) > F1X2_MAX_TILES {
            Variant::F2x2
        } else {
            Variant::F1x2
        }
    }
}

/// Fewest 4x4 output tiles for which [`Variant::for_image`] takes F(4x4). Measured on two
/// threads, F(2x2) against F(4x4) for darknet19's deep layers: 13x4 (4 tiles) 4.6 against 8.5
/// ms, 20x6 (10) 8.1 against 10.6, 40x12 (30) 30.1 against 18.5; 26x8 (14) alone 2.2 against
/// 2.1, but in the network at 416x128, where F(4x4)'s 18.9 MB of weights per 256 -> 512 layer
/// stream from memory and F(2x2)'s are 8.4 MB, 1.30-1.32 ms against 1.49-2.03 (the whole
/// forward 0.945x).
pub const F4X4_MIN_TILES: usize = 15;

/// Most 2x2 output tiles for which [`Variant::for_image`] takes F(1x2): darknet19's 13x4
/// images at 416x128 (14), where twelve 1024 x 1024 x 28 products on two threads took 0.70x
/// the time of F(2x2)'s sixteen of 14 columns (2.7-2.9 against 3.7-4.2 ms; the whole forward
/// 0.968x).
pub const F1X2_MAX_TILES: usize = 16;

/// Whether the geometry is the one this path computes: 3x3, stride 1, padding 1.
pub fn applies(g: &ConvGeometry) -> bool {
    g.kernel == 3 && g.stride == 1 && g.pad == 1 && g.is_valid()
}

/// Values of the transformed weights of `filters` filters over `channels` channels.
pub fn weights_len(variant: Variant, filters: usize, channels: usize) -> usize {
    variant.positions() * filters * channels
}

/// The workspace [`forward`] needs: one block of transformed input (with 16 floats of
/// room past each row) and of products.
pub fn workspace_len(g: &ConvGeometry, filters: usize, variant: Variant) -> usize {
    let block = tiles_per_product(g.height, g.width, variant);
    variant.positions() * (g.channels * (block + LANES) + filters * block)
}

/// Tile rows and columns of an image.
fn tiles(g: &ConvGeometry, variant: Variant) -> (usize, usize) {
    let (rows, cols) = variant.output_tile();
    (g.height.div_ceil(rows), g.width.div_ceil(cols))
}

/// Tiles one of [`forward`]'s products multiplies at most, for an image of `height x width`:
/// the columns of its B.
pub fn tiles_per_product(height: usize, width: usize, variant: Variant) -> usize {
    let (rows, cols) = variant.output_tile();
    (height.div_ceil(rows) * width.div_ceil(cols)).min(TILE_BLOCK)
}

/// The transform matrices of F(M, 3) along one axis, `A = M + 2`: F(M x N, 3x3) takes those
/// of F(M, 3) down the columns and those of F(N, 3) along the rows.
trait Transforms<const M: usize, const A: usize> {
    /// Input transform `B^T`.
    const BT: [[f32; A]; A];
    /// Filter transform `G` (written in f64 for its exact fractions, used in f32).
    const G: [[f64; 3]; A];
    /// Output transform `A^T`.
    const AT: [[f32; A]; M];
}

/// F(1, 3): no transform, the three taps' products summed.
struct F1;

impl Transforms<1, 3> for F1 {
    const BT: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    const G: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    const AT: [[f32; 3]; 1] = [[1.0, 1.0, 1.0]];
}

/// F(2, 3), interpolating at 0, 1, -1 and infinity.
struct F2;

impl Transforms<2, 4> for F2 {
    const BT: [[f32; 4]; 4] = [
        [1.0, 0.0, -1.0, 0.0],
        [0.0, 1.0, 1.0, 0.0],
        [0.0, -1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0, -1.0],
    ];
    const G: [[f64; 3]; 4] = [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
    ];
    const AT: [[f32; 4]; 2] = [[1.0, 1.0, 1.0, 0.0], [0.0, 1.0, -1.0, -1.0]];
}

/// F(4, 3), interpolating at 0, 1, -1, 2, -2 and infinity.
struct F4;

impl Transforms<4, 6> for F4 {
    const BT: [[f32; 6]; 6] = [
        [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
        [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
        [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
        [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
        [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
        [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
    ];
    const G: [[f64; 3]; 6] = [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];
    const AT: [[f32; 6]; 4] = [
        [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
        [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
        [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
        [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
    ];
}

crate::simd_dispatch! {
/// `u = G_y g G_x^T` of every filter and channel, as `α_y α_x` row-major `filters x channels`
/// matrices. `weights`: `[filters][channels][3][3]`; `u`: [`weights_len`].
pub fn transform_weights(
    variant: Variant,
    weights: &[f32],
    filters: usize,
    channels: usize,
    u: &mut [f32],
) {
    debug_assert_eq!(weights.len(), filters * channels * 9, "weights length");
    debug_assert_eq!(
        u.len(),
        weights_len(variant, filters, channels),
        "transformed length"
    );
    let plane = filters * channels;
    match variant {
        Variant::F1x2 => weights_with::<1, 3, F1, 2, 4, F2>(weights, plane, u),
        Variant::F2x2 => weights_with::<2, 4, F2, 2, 4, F2>(weights, plane, u),
        Variant::F4x4 => weights_with::<4, 6, F4, 4, 6, F4>(weights, plane, u),
    }
}
}

/// `u = G_y g G_x^T` with `G_y` of `AY x 3` (down the columns) and `G_x` of `AX x 3`.
#[inline(always)]
fn weights_with<const MY: usize, const AY: usize, TY, const MX: usize, const AX: usize, TX>(
    weights: &[f32],
    plane: usize,
    u: &mut [f32],
) where
    TY: Transforms<MY, AY>,
    TX: Transforms<MX, AX>,
{
    // Filter-channel pairs in the vector lanes, `LANES` at a time, each of the `α_y α_x`
    // values written as a contiguous run: a pair at a time, into as many places far apart,
    // took 200-300 ns a pair.
    let gy_rows: [[f32; 3]; AY] = std::array::from_fn(|i| TY::G[i].map(|v| v as f32));
    let gx_rows: [[f32; 3]; AX] = std::array::from_fn(|j| TX::G[j].map(|v| v as f32));
    let mut taps = [[0.0f32; LANES]; 9];
    for start in (0..plane).step_by(LANES) {
        let valid = LANES.min(plane - start);
        for (lane, filter) in weights[9 * start..9 * (start + valid)]
            .chunks_exact(9)
            .enumerate()
        {
            for (tap, &value) in taps.iter_mut().zip(filter) {
                tap[lane] = value;
            }
        }
        for (i, gy_i) in gy_rows.iter().enumerate() {
            // t = G_y g (row i of AY x 3), then u = t G_x^T (row i of AY x AX).
            let t: [Lanes; 3] =
                std::array::from_fn(|l| combine(gy_i, &[taps[l], taps[3 + l], taps[6 + l]]));
            for (j, gx_j) in gx_rows.iter().enumerate() {
                let value = combine(gx_j, &t);
                let at = (i * AX + j) * plane + start;
                if valid == LANES {
                    u[at..at + LANES].copy_from_slice(&value);
                } else {
                    u[at..at + valid].copy_from_slice(&value[..valid]);
                }
            }
        }
    }
}

/// Transformed weights as [`forward`] reads them: the `α_y α_x` `filters x channels` matrices of
/// [`transform_weights`], packed once for the product that suits the images' tile count
/// where the CPU has our kernels (so that inference reads them as one stream and never
/// copies them), else kept as they are.
#[derive(Debug, Clone, Default)]
pub struct TransformedWeights {
    variant: Variant,
    /// Transformed for half-precision storage ([`TransformedWeights::update_halved`]).
    for_half: bool,
    filters: usize,
    channels: usize,
    matrices: Matrices,
}

/// The `α_y α_x` matrices, in the layout of the product that multiplies them.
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
    /// Transforms `weights` (`[filters][channels][3][3]`) for images of `height x width`: in
    /// the [`Variant`] and layout that suit them. Fails where their memory cannot be had.
    pub fn new(
        weights: &[f32],
        filters: usize,
        channels: usize,
        height: usize,
        width: usize,
    ) -> Result<Self, AllocError> {
        let mut u = Self::default();
        u.update(weights, filters, channels, height, width)?;
        Ok(u)
    }

    /// Transforms `weights` anew into this value for images of `height x width`, reusing
    /// its matrices' allocations where their layout stays. Fails, instead of aborting, where
    /// their memory cannot be had (inference's copy of a model's weights, made once), its
    /// matrices left empty then.
    pub fn update(
        &mut self,
        weights: &[f32],
        filters: usize,
        channels: usize,
        height: usize,
        width: usize,
    ) -> Result<(), AllocError> {
        let (variant, layout) = suited(height, width, false);
        self.update_with(weights, filters, channels, variant, layout, &mut Vec::new())?;
        self.for_half = false;
        Ok(())
    }

    /// [`TransformedWeights::update`] with `scratch` for the transform before its matrices
    /// are packed (grown as needed, and kept by the caller): for weights transformed every
    /// step, which would otherwise allocate and fault in the whole transform each time.
    /// Training's, whose memory was checked against the limit for training before its first
    /// step: an allocation failure here is fatal, as a tensor's.
    pub fn update_in(
        &mut self,
        weights: &[f32],
        filters: usize,
        channels: usize,
        height: usize,
        width: usize,
        scratch: &mut Vec<f32>,
    ) {
        let (variant, layout) = suited(height, width, false);
        if let Err(e) = self.update_with(weights, filters, channels, variant, layout, scratch) {
            panic!("transforming a {filters}x{channels} convolution's weights: {e}");
        }
        self.for_half = false;
    }

    /// [`TransformedWeights::update`] for inference with the weights stored in half precision
    /// where their layout has that form (the narrow product's: the small deep images', whose
    /// products stream the weights from memory; see [`NarrowMatrix::halve`]): half the bytes,
    /// each weight rounded by up to 2^-11 relative. The variant is the one that suits these
    /// images in half precision. Returns whether every matrix was halved; fails as
    /// [`TransformedWeights::update`] does.
    pub fn update_halved(
        &mut self,
        weights: &[f32],
        filters: usize,
        channels: usize,
        height: usize,
        width: usize,
    ) -> Result<bool, AllocError> {
        let (variant, layout) = suited(height, width, true);
        self.update_with(weights, filters, channels, variant, layout, &mut Vec::new())?;
        self.for_half = true;
        Ok(match &mut self.matrices {
            // Every matrix tries (`&`, not `&&`), whether or not one before it could.
            Matrices::Narrow(all) => all.iter_mut().fold(true, |all, m| m.halve() & all),
            _ => false,
        })
    }

    /// Whether these weights are in the variant and layout that suit images of
    /// `height x width` (in the precision they were transformed for).
    pub fn suits(&self, height: usize, width: usize) -> bool {
        (self.variant, self.layout()) == suited(height, width, self.for_half)
    }

    /// The algorithm these weights are transformed for.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    fn layout(&self) -> Layout {
        match self.matrices {
            Matrices::Plain(_) => Layout::Plain,
            Matrices::Packed(_) => Layout::Packed,
            Matrices::Narrow(_) => Layout::Narrow,
        }
    }

    fn update_with(
        &mut self,
        weights: &[f32],
        filters: usize,
        channels: usize,
        variant: Variant,
        layout: Layout,
        scratch: &mut Vec<f32>,
    ) -> Result<(), AllocError> {
        self.variant = variant;
        self.filters = filters;
        self.channels = channels;
        let (mut plain, packed, narrow) = match std::mem::take(&mut self.matrices) {
            Matrices::Plain(plain) => (plain, Vec::new(), Vec::new()),
            Matrices::Packed(packed) => (std::mem::take(scratch), packed, Vec::new()),
            Matrices::Narrow(narrow) => (std::mem::take(scratch), Vec::new(), narrow),
        };
        let len = weights_len(variant, filters, channels);
        crate::try_room(&mut plain, len)?;
        plain.resize(len, 0.0);
        transform_weights(variant, weights, filters, channels, &mut plain);
        let plane = filters * channels;
        let u = |xi: usize| MatView::dense(&plain[xi * plane..][..plane], filters, channels);
        self.matrices = match layout {
            Layout::Plain => Matrices::Plain(plain),
            Layout::Packed => {
                let all = repack_all(packed, variant, u, PackedMatrix::try_repack)?;
                *scratch = plain;
                Matrices::Packed(all)
            }
            Layout::Narrow => {
                let all = repack_all(narrow, variant, u, NarrowMatrix::try_repack)?;
                *scratch = plain;
                Matrices::Narrow(all)
            }
        };
        Ok(())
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

/// The variant and the layout of its matrices for images of `height x width`, with the
/// weights to be stored in half precision or not: the layout follows the tile count of the
/// variant's products. F(1x2)'s products of twice F(2x2)'s tiles take the packed product,
/// which keeps f32; halved on the narrow one, F(2x2)'s weights are 2/3 of F(1x2)'s bytes (at
/// 416x128, 0.81x the f32 network's time against F(1x2)'s 0.97x). Where F(2x2)'s products
/// would not take the narrow product (a CPU without it), nothing can be halved and F(1x2)
/// stays: half weights then change nothing.
fn suited(height: usize, width: usize, half: bool) -> (Variant, Layout) {
    let halves_as_f2x2 =
        || Layout::for_tiles(tiles_per_product(height, width, Variant::F2x2)) == Layout::Narrow;
    let variant = match Variant::for_image(height, width) {
        Variant::F1x2 if half && halves_as_f2x2() => Variant::F2x2,
        variant => variant,
    };
    let tiles = tiles_per_product(height, width, variant);
    (variant, Layout::for_tiles(tiles))
}

/// `all` made `variant`'s `α_y α_x` matrices, the ξ-th repacked from `u(ξ)`, keeping the
/// allocations it has.
fn repack_all<'a, T: Default>(
    mut all: Vec<T>,
    variant: Variant,
    u: impl Fn(usize) -> MatView<'a>,
    repack: fn(&mut T, MatView) -> Result<(), AllocError>,
) -> Result<Vec<T>, AllocError> {
    all.resize_with(variant.positions(), T::default);
    for (xi, matrix) in all.iter_mut().enumerate() {
        repack(matrix, u(xi))?;
    }
    Ok(all)
}

/// Tiles the transforms handle at once, one to a vector lane.
const LANES: usize = 16;

/// One value of each of [`LANES`] tiles.
type Lanes = [f32; LANES];

/// `Σ_c coefficients[c] values[c]`, lane by lane. The coefficients are the constant
/// matrices': the zero terms are skipped and the unit ones come to plain additions.
#[inline(always)]
fn combine<const A: usize>(coefficients: &[f32; A], values: &[Lanes; A]) -> Lanes {
    // -0 is the identity of addition (+0 is not, for -0).
    let mut sum = [-0.0f32; LANES];
    for (&k, v) in coefficients.iter().zip(values) {
        if k != 0.0 {
            for (s, x) in sum.iter_mut().zip(v) {
                *s += k * x;
            }
        }
    }
    sum
}

/// The lanes `values[start..]`, of which the first `valid` count: the rest are whatever
/// follows them, or zero past the end of `values`.
#[inline(always)]
fn load(values: &[f32], start: usize, valid: usize) -> Lanes {
    let mut lanes = [0.0; LANES];
    match values.get(start..start + LANES) {
        // Whole vectors even where fewer lanes count: a short copy here (memcpy) followed by
        // the vector's load stalls on store forwarding.
        Some(all) => lanes.copy_from_slice(all),
        None => lanes[..valid].copy_from_slice(&values[start..start + valid]),
    }
    lanes
}

/// A run of `len` tiles of one tile row, from tile column `col`, at `offset` in its block.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    row: usize,
    col: usize,
    len: usize,
    offset: usize,
}

/// The tiles `first..first + count` (row-major over `tile_cols` columns), row by row.
fn segments(tile_cols: usize, first: usize, count: usize) -> impl Iterator<Item = Segment> {
    let (mut next, end) = (first, first + count);
    std::iter::from_fn(move || {
        (next < end).then(|| {
            let (row, col) = (next / tile_cols, next % tile_cols);
            let len = (tile_cols - col).min(end - next);
            let segment = Segment {
                row,
                col,
                len,
                offset: next - first,
            };
            next += len;
            segment
        })
    })
}

/// Floats of one thread's scratch: the phases of F(4x4)'s 6 input rows, the larger need.
const SCRATCH_LEN: usize = 6 * 4 * (TILE_BLOCK + 2 + LANES);

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Makes this thread's transform scratch now (see [`crate::gemm::warm_up_thread`]).
pub(crate) fn warm_up_thread() {
    with_scratch(|_| ());
}

/// Runs `f` on this thread's scratch of [`SCRATCH_LEN`] floats.
fn with_scratch<R>(f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with(|scratch| {
        let mut scratch = scratch.borrow_mut();
        scratch.resize(SCRATCH_LEN, 0.0);
        f(&mut scratch)
    })
}

/// `phases[q * stride + t] = line[M (col + t - 1) + q]` for the `groups` groups of `M` pixels
/// from the one before tile column `col`, zero off the line, or everywhere for a row off the
/// image (`None`).
#[inline(always)]
fn split_phases<const M: usize>(
    line: Option<&[f32]>,
    col: usize,
    groups: usize,
    phases: &mut [f32],
    stride: usize,
) {
    let Some(line) = line else {
        for phase in phases.chunks_mut(stride).take(M) {
            phase[..groups].fill(0.0);
        }
        return;
    };
    // The groups wholly on the line, `inside`, are split lane-wise; the rest pixel by pixel.
    let first = usize::from(col == 0);
    let end = (line.len() / M + 1)
        .saturating_sub(col)
        .clamp(first, groups);
    for t in (0..first).chain(end..groups) {
        for q in 0..M {
            let x = (M * (col + t) + q).checked_sub(M);
            phases[q * stride + t] = x.and_then(|x| line.get(x)).copied().unwrap_or(0.0);
        }
    }
    let start = M * (col + first - 1);
    let inside = &line[start..start + M * (end - first)];
    for (q, phase) in phases.chunks_mut(stride).take(M).enumerate() {
        for (p, group) in phase[first..end].iter_mut().zip(inside.chunks_exact(M)) {
            *p = group[q];
        }
    }
}

/// `v[ξ * stride + offset + t] = (B_y^T d B_x)[ξ]` of the segment's tiles of channel `x_c`
/// (`height x width`), through `phases` (at least `AY MX (len + 2 + LANES)`). Whole vectors
/// are stored: each row of `v` needs [`LANES`] floats of room past its tiles, and what spills
/// into the next segment's tiles is written over when that segment's turn comes.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn input_segment<const MY: usize, const AY: usize, TY, const MX: usize, const AX: usize, TX>(
    x_c: &[f32],
    height: usize,
    width: usize,
    segment: Segment,
    v: &mut [f32],
    stride: usize,
    phases: &mut [f32],
) where
    TY: Transforms<MY, AY>,
    TX: Transforms<MX, AX>,
{
    let n = segment.len;
    let phase_len = n + 2 + LANES;
    for (r, rows) in phases.chunks_mut(MX * phase_len).take(AY).enumerate() {
        let y = (MY * segment.row + r)
            .checked_sub(1)
            .filter(|&y| y < height);
        let line = y.map(|y| &x_c[y * width..(y + 1) * width]);
        split_phases::<MX>(line, segment.col, n + 2, rows, phase_len);
    }
    // Plain loops fill the arrays of lanes: `array::from_fn` is not inlined at this size,
    // and out of line it loses the caller's vector features.
    let mut d = [[[0.0f32; LANES]; AX]; AY];
    let mut h = [[[0.0f32; LANES]; AX]; AY];
    for t in (0..n).step_by(LANES) {
        for (r, d_r) in d.iter_mut().enumerate() {
            for (c, d_rc) in d_r.iter_mut().enumerate() {
                // Pixel c of a tile's row is phase (c - 1) mod MX of group t + 1 + (c - 1) div MX.
                let (q, group) = match c {
                    0 => (MX - 1, 0),
                    _ => ((c - 1) % MX, 1 + (c - 1) / MX),
                };
                *d_rc = load(phases, (r * MX + q) * phase_len + group + t, LANES);
            }
        }
        // Along the rows first (h = d B_x), then down the columns (B_y^T h).
        for (h_r, d_r) in h.iter_mut().zip(&d) {
            for (h_rj, bt_row) in h_r.iter_mut().zip(&TX::BT) {
                *h_rj = combine(bt_row, d_r);
            }
        }
        let mut column = [[0.0f32; LANES]; AY];
        for j in 0..AX {
            for (value, h_r) in column.iter_mut().zip(&h) {
                *value = h_r[j];
            }
            for (i, bt_row) in TY::BT.iter().enumerate() {
                let start = (i * AX + j) * stride + segment.offset + t;
                v[start..start + LANES].copy_from_slice(&combine(bt_row, &column));
            }
        }
    }
}

/// `y = A_y^T m A_x + bias` of the segment's tiles of one filter, from
/// `m[ξ * stride + offset + t]`, into its output plane `y_f` (`height x width`), dropping what
/// hangs over the bottom or right edge, through `rows` (at least `MY MX (len + LANES)`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn output_segment<const MY: usize, const AY: usize, TY, const MX: usize, const AX: usize, TX>(
    m: &[f32],
    stride: usize,
    segment: Segment,
    bias: f32,
    height: usize,
    width: usize,
    y_f: &mut [f32],
    rows: &mut [f32],
) where
    TY: Transforms<MY, AY>,
    TX: Transforms<MX, AX>,
{
    let n = segment.len;
    let row_len = n + LANES;
    // Plain loops, as in `input_segment`.
    let mut p = [[[0.0f32; LANES]; AX]; AY];
    let mut s = [[[0.0f32; LANES]; AX]; MY];
    let mut column = [[0.0f32; LANES]; AY];
    for t in (0..n).step_by(LANES) {
        let valid = LANES.min(n - t);
        for (i, p_i) in p.iter_mut().enumerate() {
            for (j, p_ij) in p_i.iter_mut().enumerate() {
                *p_ij = load(m, (i * AX + j) * stride + segment.offset + t, valid);
            }
        }
        // Down the columns first (s = A_y^T p), then along the rows (s A_x), plus the bias.
        for j in 0..AX {
            for (value, p_i) in column.iter_mut().zip(&p) {
                *value = p_i[j];
            }
            for (s_r, at_row) in s.iter_mut().zip(&TY::AT) {
                s_r[j] = combine(at_row, &column);
            }
        }
        for (r, s_r) in s.iter().enumerate() {
            for (q, at_row) in TX::AT.iter().enumerate() {
                let mut out = combine(at_row, s_r);
                for value in &mut out {
                    *value += bias;
                }
                let start = (r * MX + q) * row_len + t;
                rows[start..start + LANES].copy_from_slice(&out);
            }
        }
    }
    // Interleave the MX phases of each output row into the plane.
    let x0 = MX * segment.col;
    let cols = (MX * n).min(width - x0);
    for (r, phases) in rows.chunks(MX * row_len).take(MY).enumerate() {
        let y = MY * segment.row + r;
        if y >= height {
            break;
        }
        let line = &mut y_f[y * width + x0..y * width + x0 + cols];
        let mut groups = line.chunks_exact_mut(MX);
        for (t, group) in groups.by_ref().enumerate() {
            for (q, value) in group.iter_mut().enumerate() {
                *value = phases[q * row_len + t];
            }
        }
        let t = cols / MX;
        for (q, value) in groups.into_remainder().iter_mut().enumerate() {
            *value = phases[q * row_len + t];
        }
    }
}

crate::simd_dispatch! {
/// `v = B_y^T d B_x` of the tiles `first..first + count` of one channel `x_c`
/// (`height x width`), into `v[ξ * stride + t]` for the `α_y α_x` positions ξ (rows with
/// [`LANES`] floats of room past the block's tiles), through `scratch` ([`SCRATCH_LEN`]).
#[allow(clippy::too_many_arguments)]
fn transform_input(
    variant: Variant,
    x_c: &[f32],
    g: &ConvGeometry,
    first: usize,
    count: usize,
    v: &mut [f32],
    stride: usize,
    scratch: &mut [f32],
) {
    let (h, w) = (g.height, g.width);
    for segment in segments(tiles(g, variant).1, first, count) {
        match variant {
            Variant::F1x2 => {
                input_segment::<1, 3, F1, 2, 4, F2>(x_c, h, w, segment, v, stride, scratch)
            }
            Variant::F2x2 => {
                input_segment::<2, 4, F2, 2, 4, F2>(x_c, h, w, segment, v, stride, scratch)
            }
            Variant::F4x4 => {
                input_segment::<4, 6, F4, 4, 6, F4>(x_c, h, w, segment, v, stride, scratch)
            }
        }
    }
}
}

crate::simd_dispatch! {
/// `y = A_y^T m A_x + bias` of the tiles `first..first + count` of one filter, from
/// `m[ξ * stride + t]`, into its output plane `y_f` (`height x width`), through `scratch`
/// ([`SCRATCH_LEN`]).
#[allow(clippy::too_many_arguments)]
fn transform_output(
    variant: Variant,
    m: &[f32],
    stride: usize,
    g: &ConvGeometry,
    first: usize,
    count: usize,
    bias: f32,
    y_f: &mut [f32],
    scratch: &mut [f32],
) {
    let (h, w) = (g.height, g.width);
    for s in segments(tiles(g, variant).1, first, count) {
        match variant {
            Variant::F1x2 => {
                output_segment::<1, 3, F1, 2, 4, F2>(m, stride, s, bias, h, w, y_f, scratch)
            }
            Variant::F2x2 => {
                output_segment::<2, 4, F2, 2, 4, F2>(m, stride, s, bias, h, w, y_f, scratch)
            }
            Variant::F4x4 => {
                output_segment::<4, 6, F4, 4, 6, F4>(m, stride, s, bias, h, w, y_f, scratch)
            }
        }
    }
}
}

/// `y = w * x + bias` for `batch` images, with `u` the [`TransformedWeights`] of `w` (whose
/// [`Variant`] this follows). `x`: `[batch][g.channels][g.height][g.width]`; `y`:
/// `[batch][filters][g.height][g.width]`; `workspace`: at least [`workspace_len`]. Transforms
/// run in parallel over channels and filters and the `α_y α_x` products in parallel with each
/// other, each on one thread, so the result does not depend on the thread count.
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
    let variant = u.variant;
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
        workspace.len() >= workspace_len(g, filters, variant),
        "workspace length"
    );
    let c = g.channels;
    let positions = variant.positions();
    let plane = g.height * g.width;
    let (tile_rows, tile_cols) = tiles(g, variant);
    let all_tiles = tile_rows * tile_cols;
    let parallel = par.degree() > 1;
    for (x_b, y_b) in x.chunks(c * plane).zip(y.chunks_mut(filters * plane)) {
        for first in (0..all_tiles).step_by(TILE_BLOCK) {
            let count = TILE_BLOCK.min(all_tiles - first);
            // v[channel][ξ][tile], so that each channel's transform writes its own run, with
            // room for whole vectors past each row's tiles.
            let row = count + LANES;
            let (v, rest) = workspace.split_at_mut(positions * c * row);
            let m = &mut rest[..positions * filters * count];
            let input = |(ch, v_c): (usize, &mut [f32])| {
                let x_c = &x_b[ch * plane..(ch + 1) * plane];
                with_scratch(|s| transform_input(variant, x_c, g, first, count, v_c, row, s))
            };
            crate::for_each_chunk_mut(parallel, v, positions * row, input);
            // m[ξ][filter][tile] = u[ξ] (filters x channels) v[.][ξ][.] (channels x tiles).
            // With threads, the products are tasks of one thread each: a free thread takes
            // the next, and there is no wait for all threads within each product.
            let v = &*v;
            let multiply = |(xi, m_xi): (usize, &mut [f32])| {
                let v_xi = MatView::row_major(&v[xi * row..], c, count, positions * row);
                u.multiply(xi, v_xi, m_xi, count);
            };
            crate::for_each_chunk_mut(parallel, m, filters * count, multiply);
            let m = &*m;
            let output = |(f, y_f): (usize, &mut [f32])| {
                let (m_f, stride) = (&m[f * count..], filters * count);
                let b = bias.map_or(0.0, |b| b[f]);
                with_scratch(|s| transform_output(variant, m_f, stride, g, first, count, b, y_f, s))
            };
            crate::for_each_chunk_mut(parallel, y_b, plane, output);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::reference;
    use crate::testing::*;
    use proptest::prelude::*;

    /// [`check_at_level`] at every SIMD level this CPU runs: the layouts each level has.
    fn check(g: ConvGeometry, batch: usize, filters: usize, seed: u64) {
        at_every_level(|| check_at_level(g, batch, filters, seed));
    }

    fn check_at_level(g: ConvGeometry, batch: usize, filters: usize, seed: u64) {
        let (channels, height, width) = (g.channels, g.height, g.width);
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
            layouts.push(Layout::Packed);
        }
        // The narrow product runs at every level (the engine takes it where it pays).
        layouts.push(Layout::Narrow);
        let all: Vec<TransformedWeights> = [Variant::F1x2, Variant::F2x2, Variant::F4x4]
            .into_iter()
            .flat_map(|variant| layouts.iter().map(move |&layout| (variant, layout)))
            .map(|(variant, layout)| {
                let mut u = TransformedWeights::default();
                u.update_with(&w, filters, channels, variant, layout, &mut Vec::new())
                    .unwrap();
                assert_eq!((u.variant(), u.layout()), (variant, layout));
                u
            })
            .collect();
        for (par, u) in pars()
            .into_iter()
            .flat_map(|p| all.iter().map(move |u| (p, u)))
        {
            // The transforms' error grows with the terms summed, like the direct path's, and
            // with F(4x4)'s larger coefficients.
            let scale = match u.variant() {
                Variant::F1x2 | Variant::F2x2 => 1e-5,
                Variant::F4x4 => 4e-5,
            };
            let tol = scale * ((9 * channels) as f32).sqrt().max(1.0);
            let mut ws = vec![f32::NAN; workspace_len(&g, filters, u.variant())];
            let mut y = vec![f32::NAN; want.len()];
            forward(par, &g, batch, filters, &x, u, Some(&bias), &mut y, &mut ws);
            let err = max_rel_err(&y, &want);
            let what = format!(
                "{g:?} b{batch} f{filters} {par:?} {:?} {:?}",
                u.variant(),
                u.layout()
            );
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
            check(same_3x3(channels, height, width), batch, filters, seed);
        }
    }

    #[test]
    fn several_tile_blocks_and_a_ragged_last_one() {
        // 23 x 45 pixels: 12 x 23 = 276 tiles, one full block of 256 and one of 20, with odd
        // sizes so the last tile row and column hang over the edge.
        const { assert!(12 * 23 > TILE_BLOCK) };
        check(same_3x3(5, 23, 45), 2, 7, 9);
        // 70 x 70: F(4x4)'s 18 x 18 = 324 tiles, blocks that start and end within a row.
        check(same_3x3(3, 70, 70), 1, 4, 11);
    }

    #[test]
    fn segments_cover_a_block_row_by_row() {
        let all: Vec<Segment> = segments(7, 5, 17).collect();
        let at = |row, col, len, offset| Segment {
            row,
            col,
            len,
            offset,
        };
        assert_eq!(
            all,
            [
                at(0, 5, 2, 0),
                at(1, 0, 7, 2),
                at(2, 0, 7, 9),
                at(3, 0, 1, 16)
            ]
        );
        assert_eq!(segments(7, 0, 0).count(), 0);
    }

    #[test]
    fn transformed_weights_of_a_delta_filter_pass_the_input_through() {
        // The centre tap alone: the output is the input.
        let mut w = vec![0.0f32; 9];
        w[4] = 1.0;
        let g = same_3x3(1, 5, 3);
        let x = random(15, 3);
        for variant in [Variant::F1x2, Variant::F2x2, Variant::F4x4] {
            let mut u = TransformedWeights::default();
            u.update_with(&w, 1, 1, variant, Layout::Plain, &mut Vec::new())
                .unwrap();
            let mut y = vec![0.0; 15];
            let mut ws = vec![0.0; workspace_len(&g, 1, variant)];
            forward(Par::Seq, &g, 1, 1, &x, &u, None, &mut y, &mut ws);
            assert!(max_rel_err(&y, &x) < 1e-6, "{variant:?}");
        }
        assert!(!applies(&ConvGeometry { stride: 2, ..g }));
        assert!(!applies(&ConvGeometry {
            kernel: 1,
            pad: 0,
            ..g
        }));
    }

    #[test]
    fn the_layout_follows_the_tile_count() {
        let (f1, f2, f4) = (Variant::F1x2, Variant::F2x2, Variant::F4x4);
        let w = random(4 * 3 * 9, 1);
        // A 13x4 image: F(1x2)'s 28 tiles; a 52x16 image: F(4x4)'s 52.
        let mut u = TransformedWeights::new(&w, 4, 3, 4, 13).unwrap();
        assert_eq!(u.variant(), f1);
        assert!(u.suits(4, 13) && !u.suits(16, 52));
        u.update(&w, 4, 3, 16, 52).unwrap();
        assert_eq!(u.variant(), f4);
        assert!(u.suits(16, 52) && !u.suits(4, 13));
        // In half precision, F(2x2)'s 14 tiles at 13x4 on the narrow product where it runs;
        // elsewhere nothing halves and F(1x2) stays.
        let halved = u.update_halved(&w, 4, 3, 4, 13).unwrap();
        let narrow_pays = narrow::pays(14);
        assert!(
            !narrow::pays(28),
            "F(1x2)'s 28 tiles take the packed product"
        );
        assert_eq!(u.variant(), if narrow_pays { f2 } else { f1 });
        assert!(u.suits(4, 13) && !u.suits(16, 52));
        assert_eq!(halved, narrow_pays);
        if narrow_pays {
            // The packed product for F(1x2)'s 28 tiles and the 52, the narrow one for 14.
            assert_eq!(suited(4, 13, false).1, Layout::Packed);
            assert_eq!(u.layout(), Layout::Narrow);
            u.update(&w, 4, 3, 16, 52).unwrap();
            assert_eq!(u.layout(), Layout::Packed);
            assert!(
                !u.update_halved(&w, 4, 3, 16, 52).unwrap(),
                "no half-precision packed layout"
            );
        } else if packed::available() {
            assert_eq!(u.layout(), Layout::Packed);
        } else {
            assert_eq!(u.layout(), Layout::Plain);
        }
        assert_eq!(tiles_per_product(1000, 1000, f2), TILE_BLOCK);
        assert_eq!(tiles_per_product(5, 3, f2), 6);
        assert_eq!(tiles_per_product(5, 3, f4), 2);
        assert_eq!(tiles_per_product(5, 3, f1), 10);
        // F(4x4) from the images where its 4x4 tiles are many, F(1x2) on the fewest.
        assert_eq!(Variant::for_image(4, 13), f1);
        assert_eq!(Variant::for_image(6, 20), f2);
        assert_eq!(Variant::for_image(8, 26), f2);
        assert_eq!(Variant::for_image(12, 40), f4);
        assert_eq!(Variant::for_image(32, 104), f4);
    }
}
