"""Junction-aware, label-aware Taubin smoothing of a conforming multi-label surface.

Vertices are classified by the label pairs (interfaces) of their faces:

* **interface** vertices (all faces on one label pair) are smoothed within their
  interface: the umbrella operator over all their neighbours, which all lie on
  that interface or on its bounding junction curves;
* **curve** vertices (faces of two or more label pairs, i.e. three labels, and
  exactly two junction-edge neighbours) are smoothed along their junction curve:
  weight 1 for the two curve neighbours and ``w_cross`` for each neighbour off the
  curve, on the adjacent interfaces (across labels). ``w_cross = 0`` is strict
  curve smoothing; a small positive weight lets a staircase junction relax toward
  the surfaces that meet there instead of keeping its voxel ridge. This is the
  only place where ``w_cross`` acts: on an interface every neighbour belongs to
  the same label pair, so no neighbour is "cross-label" there;
* **corner** vertices (curve ends, branch points, four or more labels) stay fixed,
  except with ``regions`` (below) where a region's surface passes through them.

With ``regions`` (composite regions, first kept smoothest; the pipeline passes its
schema's, the BraTS tumour core first, see
:data:`meshsmooth.multilabel.pipeline.REGION_PRIORITY`), a curve vertex whose three
labels the first region holding one or two of them splits is smoothed as a vertex of
that region's surface: weight 1 for its neighbours on the two sheets that bound the
region, 0 on the third (between the two labels on the same side), so the region has
no crease along the curves where the labels inside it meet, and the third sheet
follows. The volume correction then weighs each vertex ``0.6 ** rank`` of the first
region whose surface passes through it (:func:`region_sheets`), so the labels inside
a region trade volume across the sheets they share before its surface moves. On the
BraTS cases the tumour core's curvature spread falls 0.461 / 0.603 -> 0.394 / 0.527;
the whole tumour's stays within 1 %; the enhancing label, whose surface now meets
the core's sheets at a crease, goes 0.485 / 0.634 -> 0.482 / 0.667 (its mean aspect
ratio on pat0002 1.172 -> 1.192). (Figures before the fairing below.)

A corner (where the labels inside a region end on its surface: four labels, or a
curve's end) is then a regular point of that region's surface wherever the region's
faces make one closed fan around it; it moves as a vertex of that surface (the
umbrella over its neighbours there, :func:`_corner_regions`) instead of staying put,
and the curves inside the region that end there follow. Held, each such corner was a
spike on the core: on BraTS pat0001 / pat0002 383 / 103 corners move, their share of
the core's curvature spread (area-weighted squared deviation) falls 11.8 % -> 2.7 % on
pat0001, the core's spread 0.372 / 0.494 -> 0.357 / 0.486, every other label and region
within 1 %, Dice within 0.003 (necrosis on pat0002 0.956 -> 0.953).

Optionally (``placement="surface_nets"``), before the Taubin iterations, every
vertex is moved off the voxel staircase by constrained smoothing
(:func:`place_vertices`): umbrella steps with the same vertex classes (curve
vertices along their curve only, corners fixed), each vertex clamped to the
1-voxel cube centred on its starting lattice position, as VTK's SurfaceNets3D
places its vertices. The topology, and so conformity and watertightness, is that
of the cuberille. It is opt-in: on the real BraTS cases
(``benchmarks/bench_multilabel.py --compare-placement``) it lowers the curvature
spread only on edema and the whole tumour (whole tumour 1.34 -> 1.32 and
1.18 -> 1.03 times plain Taubin's) and not on the enhancing rim or the tumour core,
while Dice falls (non-enhancing 0.99 -> 0.81-0.87, enhancing 0.95-0.96), triangles
get worse (mean R/(2r) up to 1.2-1.9) and the volume correction, which must
re-inflate what the clamped placement thinned, makes 202-604 crossing face pairs.

One iteration is one shrink step (``lam > 0``) and one inflate step (``mu < -lam``),
with one sparse CSR operator built once. Every vertex is moved once for all the
labels that share it, so no gap or overlap can open between labels.

During the Taubin iterations every vertex is held in the box of half-width
``hold_voxels`` (0.5) voxels around its start, along the volume's own axes: with 0.5 the
cube between the eight voxel centres around its voxel corner, the constraint of
Gibson's constrained surface nets (1998). Of more than ``_FLIP_AFTER`` (5) iterations,
the triangles are relaxed and flipped once after the first five, so the rest run on
near-equilateral triangles, where the umbrella smooths more evenly than on the
cuberille's split squares (fifteenth session). The flips alone take every BraTS label's
curvature spread 0.5-9.5 % lower but move the small labels across their voxel centres
(pat0002's 163-voxel necrosis Dice 0.946 -> 0.918); with the hold (measured against the
centroid relaxation's code, pat0001 / pat0002): tumour core 0.350 / 0.477 -> 0.338 /
0.467, whole tumour 0.373 / 0.380 -> 0.370 / 0.381, edema 0.408 / 0.408 -> 0.404 / 0.406,
non-enhancing 0.629 / 0.609 -> 0.619 / 0.600, and the Dice up on every label and region
but pat0001's non-enhancing label (0.9849 -> 0.9843): pat0002's edema 0.9922 -> 0.9949,
non-enhancing 0.9683 -> 0.9781, enhancing 0.9885 -> 0.9926, tumour core 0.9929 -> 0.9963
(its necrosis stays 0.9464). A ball of half-width 0.75 voxel instead of the box gave
higher Dice still but left more of the terraces of digitised balls; holding only after
each inflate step kept the terraces off the balls and cost the necrosis Dice (0.929).
On large, gently curved surfaces smoothed for 40 iterations the box keeps some terraces:
sigma x R 1.077 / 1.980 on balls of radius 20 / 40 voxels, against 0.950 / 1.580 with
``hold_voxels=0`` (and 0.936 / 1.793 before the mid-way flips); at the default 15
iterations the hold costs little (1.735 / 3.138 against 1.651 / 2.934).

After the Taubin iterations, ``fair_passes`` (3) passes of curvature fairing
(:func:`meshsmooth.multilabel._kernels.fair_steps`, Schneider & Kobbelt's criterion: the
mean curvature equal to its 1-ring average) move each interface vertex along its
normal, at most 0.03 voxel a pass: the uniform umbrella leaves vertex-scale
curvature noise on the cuberille (valence 4 and 6 vertices side by side), which this
evens out; every BraTS label's curvature spread falls 4-10 %, the largest Dice cost is
0.011 (pat0002's 163-voxel necrosis; 2-10 % and 0.021 with the centroid relaxation
below). Then the triangles are improved without changing the shape: tangential
relaxation, then (by default three times) Delaunay edge flips inside each interface (:mod:`meshsmooth.multilabel.flips`) and relaxation again.
The relaxation moves each interface vertex toward the area-weighted mean of its
faces' centroids, within its tangent plane (curve vertices along their curve by the
umbrella). The cuberille's right isosceles triangles (mean ``R / (2 r)`` 1.207) become
near-equilateral (1.08-1.16 on compact BraTS labels, below marching cubes + Taubin's
1.15-1.29, on every label and region). Fifteenth session: the umbrella's neighbour
average, used before, left thin wedges where a vertex next to a junction curve has
an irregular valence (faces with one curve vertex: mean 1.31 on pat0002's enhancing
label, most of them obtuse with a short sheet edge opposite the curve vertex). The
area-weighted centroid took pat0002's enhancing label 1.192 -> 1.151 and tumour core
1.163 -> 1.132 (marching cubes + Taubin: 1.166, 1.156), every other label and region
by 0.018-0.057; the curvature spread fell with it (tumour core 0.357 / 0.486 -> 0.350
/ 0.477, whole tumour 0.379 / 0.396 -> 0.373 / 0.380, none rose) and Dice stayed within
0.001, except pat0002's 163-voxel necrosis (0.953 -> 0.946). Last, each component of
each label is brought back to its voxel volume by
:func:`meshsmooth.multilabel.volume.correct_volumes`; where that pushes one sheet
of the surface through another (a re-inflated one-voxel speck or hole next to a
sheet it touches on the voxel grid: 19 face pairs on BraTS pat0001, 9 on pat0002),
the neighbourhood of the crossing faces is blended back toward the crossing-free
voxel boundary and corrected again locally (see ``_correct_without_crossings``),
so no crossing is introduced. Where the correction folds a triangle nearly flat
(aspect ratio above ``_SLIVER_AR``, 8: an obtuse corner pushed onto the opposite edge;
pat0002 at 20 iterations had one of 223), its neighbourhood is relaxed and flipped and
its volumes corrected again locally (:func:`_mend_slivers`; sixteenth session;
cluster by cluster where they cannot all be mended together, seventeenth). The
same repair takes any crossing left on the
surface, whatever made it: on noisy label maps (voxel noise, where labels touch at
split edges and corners everywhere) the Taubin steps, the relaxation and the flips
next to those contacts make some; where blending halfway does not undo them, the
neighbourhood is put on the staircase itself, and where flips folded it beyond
that, the smoothing is done again with no flip or relaxation within
``_FREEZE_RINGS`` rings of the faces that still cross (``meta['smoothing']['flips_frozen']``;
BraTS pat0001 with 3 % label noise: 74 vertices, mean aspect ratio 1.20 instead of
1.27 without flips), and without flips at all (``meta['smoothing']['flips_dropped']``),
where the sliver mending may still flip the edges of near-flat faces, each round
checked for crossings (``volume_correction['sliver_flips']``, seventeenth session).
Since the nineteenth session the frozen set grows around the crossings each try leaves,
for up to ``_FREEZE_TRIES`` tries, and of all the results the one kept has the fewest
crossings, then the fewest faces above ``_SELECT_AR`` (where the crossing repair put
flipped faces back on the staircase, one can lie flat along a split edge), then the
lowest mean aspect ratio; before, the first frozen try was kept wherever it left fewer
crossings, else the result without flips. On pat0001 with another 3 % of label noise
(seed 1) the third try leaves no crossing: mean aspect ratio 1.304 -> 1.157, faces above
10 88 -> 2, 4.0 -> 8.0 s. Over the fuzz maps of seeds 0-399 that take this path (88 at the
defaults, 168 at 30 iterations with ``w_cross`` 0, 176 at 40 without the hold): mean
aspect ratio 1.612 -> 1.559, 2.276 -> 1.842, 1.817 -> 1.591; faces above 10 1,166 -> 938,
3,444 -> 2,778, 2,924 -> 2,065; above 100 27 -> 15, 171 -> 47, 99 -> 26; the worst face
5,080 -> 474, 10,640 -> 49,435 (seed 379: 8 faces above 100, the worst 1,453, before; 2,
the worst 49,435, now), 9,276 -> 1,124. Clean maps (every BraTS case) never take it: their
results are bit-identical.
Specks inside another label that smoothing collapsed (with ``w_cross=0`` and many
iterations) are pulled back by a second, thorough rescue where the Newton steps
stall (:func:`meshsmooth.multilabel.volume._correct`). A fuzz campaign of 3,000
random maps with the defaults and 3,000 with random options (iterations 0-30,
``w_cross`` 0-0.5, with and without flips and volume correction; before these
changes 11 % / 22 % of such maps kept crossings, 0.5 % of the second kind volume
errors of 4-21 %) left no crossing, every label watertight and at its voxel
volume; BraTS results are unchanged (their correction-made crossings are undone
by the first blend).

With ``regions``, after the fairing and before the last relaxation, the curves a region
splits slide within its surface (:func:`_slide_split_curves`, eighteenth session). Where a
label inside the region meets its surface as a one-voxel plate (BraTS pat0002's
non-enhancing label: all its components one voxel thick, the largest 84 voxels, laid on
the enhancing rim under the tumour core's surface), the core's surface rounds each voxel
step and the curve stayed at the step's middle: smoothing took 34 % of the volume of the
plates of 30 voxels or more and 59 % of the smaller ones, and gave 4.4 % to the rim, so the
correction along normals dented the rim next to every plate (with only the plates of 30
voxels or more corrected, the rim's spread 0.598 -> 0.632). A curve vertex moved across the
region's surface trades volume between the two labels inside without changing the
region's shape: two damped Newton steps on every component's volume with only these curve
vertices moving, in the tangent plane of the region's surface, by at most a quarter voxel,
0.3 of their edges and within the half-voxel box of their voxel corner, three rings of
interface vertices following; where a triangle would fold past ``_SLIVER_AR`` the slides
around it are undone. BraTS pat0001 / pat0002 (sigma, 1/mm): tumour core 0.338 / 0.467 ->
0.323 / 0.453, enhancing 0.440 / 0.651 -> 0.431 / 0.623, non-enhancing 0.620 / 0.600 ->
0.597 / 0.579, edema 0.404 / 0.406 -> 0.397 / 0.402, whole tumour 0.370 / 0.381 -> 0.360 /
0.381, the non-enhancing label's Dice 0.9843 / 0.9781 -> 0.9861 / 0.9864, near-flat faces at
15-40 iterations as before or fewer; the slider path 0.399 / 0.189 -> 0.454 / 0.202 s.

What depends only on the surface's topology (oriented faces, vertex classes,
components, volume targets, movable vertices, the volume system) is computed once
per surface and kept for the last few surfaces (``_topology``): a slider change
in the app smooths the same extracted surface again. Flips keep every vertex's
class, every junction edge and every face's components, so one classification
serves all passes and only the operator follows the new edges: the operator of
the surface's own faces and its adjacency are cached too, and after a flip pass
only the adjacency rows of the flipped faces' vertices are rebuilt.

Time of such a repeated call (old and new code timed in one run, median of 7
wall, on this project's shared 2-core machine), BraTS pat0001 / pat0002 with the
app's four regions: 0.53 / 0.25 s before the changes listed
here, 0.36 / 0.16 s after, results bit-identical. The crossing search (one full
test per call) sweeps each grid cell in x over boxes, masks and vertices gathered
per cell (2.3x faster); the flip round's candidate tests skip atan2 where both
opposite angles are at most 90 degrees (their sum cannot pass pi); Taubin and
relaxation steps are one compiled pass per step, serial, since two threads cost
1.7x the CPU for a few percent of wall time on ~0.5 ms passes.

Curvature: on compact labels the area-weighted curvature spread stays above plain
Taubin's on marching cubes (tumour core 0.461 vs 0.247 on BraTS pat0001, 0.603 vs
0.353 on pat0002). ``benchmarks/bench_multilabel.py --curvature-breakdown`` splits
it (tumour core, pat0001 / pat0002): plain Taubin, 15 iterations, on the region's
own voxel-boundary mesh (no junction rules, no volume correction) already gives
0.349 / 0.500; our junction rules and relaxation bring it to 0.408 / 0.545, the
volume correction to 0.461 / 0.603. The excess lies at the scale of a few
vertices: with the mean curvature averaged over 1 ring of neighbours ours is
0.202 / 0.274 against 0.167 / 0.222, over 3 rings 0.126 / 0.169 against
0.119 / 0.154. It is shape, not the estimator: flips alone (no vertex moved) change
it by 3 % (0.426 -> 0.414 after the Taubin steps), and marching cubes + Taubin
re-triangulated by our flips and relaxation gives 0.237 (from 0.247). It is the
staircase that 15 iterations leave of the cuberille, which starts rougher than
marching cubes; it is also why our Dice is higher (tumour core 0.9996 / 0.9953
against 0.9979 / 0.9818). Curve vertices sit in a groove (mean curvature
0.31 below the mean on pat0002's tumour core) between ridges one ring away.
Of the volume correction's share (+0.053 / +0.058), components under 8 voxels
give 0.030 / 0.010 (re-inflated specks: smoothing took ~90 % of their volume,
their exact volume comes back as small round bumps that marching cubes, which
loses it, does not show), components of 512 voxels or more 0.007 / 0.027 (the
step where two components' multipliers differ across a junction curve).

Measured and not kept (tumour core sigma pat0001 / pat0002, default 0.461 / 0.603;
"Dice" is the largest per-label drop): every change that removes more of the
staircase costs more than 0.003 Dice on a thin label (the enhancing rim,
pat0002's 163-voxel necrosis, the fragmented non-enhancing label).

* Earlier sessions: the Newton direction smoothed within each component (no gain,
  crossings on pat0002); the correction filtered by umbrella steps (0.451 with the
  volumes unconverged); a projection onto the volume constraints every 1-5 Taubin
  iterations (0.450 / 0.580, necrosis Dice 0.967 -> 0.961).
* ``w_cross`` 0 / 0.05 / 0.1 / 0.15 / 0.2 / 0.5: 0.461 / 0.606 (9 and 7 crossing
  pairs), 0.450 / 0.594 (1 pair), 0.451 / 0.592 (non-enhancing Dice -0.004),
  0.453 / 0.595, 0.455 / 0.598, 0.470 / 0.610: at most 2 %.
* Weighted minimum-norm correction, ``dx = -W J^T (J W J^T)^-1 r`` with W 0.05 /
  0.3 / 0.7 on curves and 1 / 2 rings from them: 0.464 / 0.616, max distance
  1.47 mm, non-enhancing Dice -0.007 / -0.018 (the curves stay while the sheets
  inflate: a groove instead of a step). W = 1 / vertex area (along unit normals):
  0.480 / 0.664.
* The correction direction smoothed across the whole surface inside the Newton
  system (``dx = -Q J^T (J Q J^T)^-1 r``, ``Q = P^2k``, P a symmetric umbrella
  average, exact to first order): k = 2 0.458 / 0.597 (non-enhancing Dice -0.020),
  k = 4 0.471 / 0.610.
* Correction, 5 (15) interface-only Taubin iterations with curves and corners held,
  correction again: 0.435 / 0.554 (0.427 / 0.549), necrosis Dice 0.967 -> 0.932
  (0.894).
* One (two) plain umbrella steps of 0.5 on interfaces before the correction:
  0.447 / 0.591 (0.442 / 0.591), necrosis Dice 0.918 (0.886).
* 15 (40) more Taubin iterations after the flips, on the Delaunay triangles:
  0.435 / 0.576 (0.449 / 0.582), 12 crossing pairs, max distance 1.9 mm, enhancing
  Dice -0.014. The 15 iterations split 10 before / 5 after the flips: 0.452 / 0.595,
  necrosis Dice 0.946.
* One unclamped umbrella step (0.5 / 0.25) before Taubin, an MC-like start:
  0.448 / 0.596 (necrosis Dice 0.941), 0.454 / 0.600 (non-enhancing -0.007).
* 15 extra Taubin iterations of the curve vertices only (1D along the curve,
  ``w_cross`` 0.3 or 0): 0.463 / 0.607, 0.458 / 0.599.
* At a curve vertex, the off-curve weight of one of its three sheets set to 0 (the
  sheet that is not continued by the other two): found from the geometry (1-ring
  edge directions or sheet normals, on the cuberille or after 15 probe
  iterations) 0.462-0.465 / 0.603-0.608; that agrees with the label rule below at
  only 41-55 % of the curve vertices. Taken from the BraTS regions (the sheet
  whose two labels are both inside or both outside the first of tumour core, whole
  tumour, enhancing that holds one or two of the curve's three labels), it is the
  one change that removes the junction share (without volume correction 0.408 ->
  0.350, plain Taubin's 0.349), 0.413 / 0.560 with it, but non-enhancing Dice
  -0.0037 (pat0001); half weight on that sheet: 0.437 / 0.584 within the Dice
  bound, enhancing and whole tumour unchanged; whole tumour first: 0.453 / 0.560.
  It needs the label hierarchy, and the regions disagree at curves (whole tumour
  against tumour core where edema, background and enhancing meet). Twelfth
  session: kept, as ``regions`` (above), with the region-weighted volume
  correction; it trades a few thousandths of Dice on the fragmented labels
  (non-enhancing 0.9927 -> 0.985, 0.989 -> 0.970) for the tumour core's surface.
* VTK's windowed-sinc filter (Chebyshev recurrence, Hamming window, coordinates
  normalised to the bounding box) on the same junction-aware operator in place of
  the 15 Taubin iterations, corners held: 15 iterations, pass band 0.1: 0.446 / 0.584
  (necrosis Dice 0.967 -> 0.938, non-enhancing -0.013, one crossing pair on
  pat0001, max distance 1.62 mm); 20 iterations, pass band 0.05: 0.461 / 0.594 with
  21-47 crossing pairs; 30, pass band 0.02: worse everywhere (1,220 crossing pairs).
  A sharper low-pass does not remove the tumour core's excess either.
* Seventh session, on the region's own voxel-boundary mesh with plain Taubin (no
  junction rules, no volume correction; tumour core pat0001 0.349, Dice 0.9997):
  cotangent weights 0.367-0.382; edge weights 1 / length recomputed every step
  0.333 (Dice 0.9999), 1 / length^2 0.309 (Dice 0.9885); every quad split in four
  at its centre 0.472; one diagonal direction for all quads 0.346; 30 / 60 / 120
  iterations 0.313 / 0.446 / 3.65 (the inflate steps blow small parts up; marching
  cubes + Taubin: 0.229 / 0.252 / 0.732). Marching cubes' own surface with
  cotangent Taubin: 0.265 at Dice 0.9997. Valence-4 vertices (the staircase's
  corners, a fifth of the vertices) hold half of the spread.
* Eighth session, a marching-cubes-like start (probe, not kept): the cuberille's
  dual, one vertex per voxel face at its centre (where marching cubes puts its
  vertices on a mask), one per junction edge at its midpoint and one per corner;
  each fan of one interface's faces around a cuberille vertex becomes a polygon,
  triangulated by shortest diagonals. Every label is watertight, 0 crossings.
  Plain Taubin on its tumour-core mesh: 0.316 / 0.456 (cuberille 0.349 / 0.500,
  marching cubes 0.247 / 0.353; the junction points stay on the staircase).
  Through this smoother: 0.408 on pat0001 without the volume correction (the
  cuberille's figure; 0.425 without relaxation and flips, so the junction rules
  cost more here than on the cuberille), 0.473 / 0.548 with it. Whole tumour
  0.388 / 0.353, but necrosis Dice on pat0002 0.905, non-enhancing 0.969 / 0.942,
  and 12 / 1 crossing pairs left. Its face vertices slid along their voxel edge to
  where Gaussian-blurred (sigma 1 voxel) indicators of the two labels are equal
  (signs consistent on 57 % of faces): 0.468 / 0.549, Dice lower again. A better
  start alone does not close the gap; the junction rules and the correction hold
  the rest.
* Twelfth session, curvature fairing (Schneider & Kobbelt's criterion, the mean
  curvature equal to its 1-ring average; first measured as below without the
  regions, then kept with them at 3 passes, see ``_FAIR_STEP``): after the Taubin
  steps, before relaxation and flips, each interface vertex moved along its normal by
  ``beta (H_ring - H_i) / g_i`` (``g_i = sum_j (cot a_ij + cot b_ij) / (4 A_i)``,
  the rate at which such a move changes ``H_i``; curve and corner vertices held;
  each move capped). 5 passes, beta 0.3, cap 0.03 mm: every label and region lower,
  pat0001 / pat0002 tumour core 0.438 / 0.574, whole tumour 0.367 / 0.375 (MC +
  Taubin 0.299 / 0.376), edema 0.412 / 0.438, enhancing 0.450 / 0.605; aspect
  ratios unchanged, no crossings. But it is vertex-scale: over 1 ring the tumour
  core goes 0.202 -> 0.196 and over 3 rings not at all (0.126 -> 0.125), and
  rendered side by side the two surfaces differ only in a few small bumps. It
  costs Dice on thin labels (pat0002 necrosis 0.967 -> 0.938, enhancing
  0.9970 -> 0.9923 on pat0001; a cap of 0.02 mm still 0.941), and without the cap
  20 passes folded faces (mean aspect ratio 800 on pat0001's necrosis). The
  junction curves, where most of the tumour core's excess lies (pat0002: 85 % of
  its area within 2 rings of a curve), are untouched by it.
* Thirteenth session (tumour core, defaults with free corners 0.357 / 0.486; MC +
  Taubin 0.247 / 0.353): 25 / 40 Taubin iterations 0.344 / 0.463 and 0.342 / 0.454
  (Dice 0.9964 / 0.9807 at 40), saturating, the enhancing label on pat0002 stuck
  at 0.644; 25 iterations and 8 fairing passes (corners held) 0.349 / 0.461 (pat0002's
  necrosis Dice 0.883);
  correction weights divided by each vertex's area (steps of equal length along
  unit normals) 0.387 / 0.543, worse; the correction's displacement smoothed 2-20
  umbrella steps and corrected again, within 0.005. About half the excess is the
  specks kept at their voxel volume: components under 5 voxels dropped, 0.267 / 0.366
  against MC + Taubin's 0.223 / 0.300 on the same map.
* Fourteenth session (same defaults): components under 50 voxels dropped on both
  sides, 0.251 / 0.330 against 0.220 / 0.296 (whole tumour 0.326 / 0.386 against
  0.288 / 0.369, edema 0.348 / 0.377 against 0.355 / 0.363). On the whole tumour
  the curve vertices are 4 % of the area and 20 % of the spread (pat0001, specks
  dropped): a curve that the tumour core splits is smoothed as part of its surface,
  so the whole tumour's and edema's surfaces keep the crease there. The whole tumour
  first instead: whole tumour 0.347 / 0.392, tumour core 0.444 / 0.506, worse at
  the worst. Three fairing passes after the volume correction, then the correction
  again: every label 2-7 % lower (tumour core 0.349 / 0.475, whole tumour
  0.365 / 0.368) for pat0002's necrosis Dice 0.953 -> 0.935. The Taubin steps
  without the quads' diagonals in the operator (half / no weight): 0.363 / 0.501
  and 0.422 / 0.571, Dice higher. VTK's windowed sinc (Nuttall) on the same
  operator: 20 iterations, pass band 0.01, 0.339 / 0.457 but necrosis Dice 0.865;
  30 iterations diverge on pat0002 (edema 1.43: the operator is not symmetric).
  On smooth shapes the cuberille start is not the limit: on digitised balls ours
  leaves less than marching cubes + Taubin at the same iterations
  (``bench_multilabel.py --balls``).
* Fifteenth session, with the centroid relaxation (tumour core 0.350 / 0.477): the
  three fairing passes moved after the flips and relaxation (on near-equilateral
  triangles instead of the cuberille's): 0.347 / 0.471, every label 1-3 % lower,
  but the mean aspect ratio up again (pat0002's enhancing label 1.151 -> 1.166);
  three passes both before and after: 0.337 / 0.457 (whole tumour 0.356 / 0.344,
  pat0002's edema 0.377, both below marching cubes + Taubin) for pat0002's necrosis
  Dice 0.946 -> 0.921. Neither kept. Relaxation steps 2 / 8 instead of 4: within
  0.01 of the aspect ratios and 0.003 of the spreads. Relaxation and flips also
  between the Taubin steps (after 5 or 8 of the 15, or after each of 3 + 3 + 3), so
  the rest run on Delaunay triangles: tumour core 0.334 / 0.456 (5), 0.329 / 0.445
  (3 + 3 + 3), whole tumour down to 0.356 / 0.344 and pat0002's edema to 0.373
  (marching cubes + Taubin 0.376, 0.387), every label 0.5-9.5 % lower, but pat0002's
  necrosis Dice 0.946 -> 0.918 / 0.908 and every other label 0.0005-0.012 lower. The
  umbrella on near-equilateral triangles smooths more per step; like every such gain
  measured so far it moves the surface across voxel centres of the small labels,
  and the core stays 1.3x marching cubes + Taubin's. Not kept.
* Seventeenth session: the fairing applied also to the curve vertices a region
  splits, their mean curvature taken on that region's surface: 3 / 10 passes after
  the Taubin steps, tumour core 0.328 / 0.453 and 0.321 / 0.444 (from 0.338 / 0.467)
  for non-enhancing Dice 0.983 / 0.972 and 0.977 / 0.964 (from 0.984 / 0.978); 10
  passes after the volume correction, then the correction again with them held,
  0.315 / 0.429 for 0.970 / 0.956. Saturating, at the fragmented label's cost. Not
  kept.
* Eighteenth session (pat0002's enhancing label / tumour core, pat0001's tumour core;
  0.651 / 0.467, 0.338 before the slides): the curve rule of a curve the tumour core
  splits blended with the enhancing tumour's rule there (weight a on the core's): a = 0.75
  0.636 / 0.489, 0.347; 0.5 0.618 / 0.523, 0.361; the enhancing tumour first (a = 0)
  0.580 / 0.590, 0.399, and with its volume-correction weights too 0.530 / 0.617, 0.415: a
  trade between the two surfaces that never reaches plain Taubin's 0.574 / 0.500, 0.349
  on both while every volume is kept (without the volume correction a = 0.75 does:
  0.566 / 0.454, 0.298). The correction's weights by the enhancing tumour first: 0.627 /
  0.523. With the slides, a = 0.7 gave 0.565 / 0.476, 0.326 (every BraTS label and region
  at or below plain Taubin from the same start, the closest by 0.009), but moved by
  +-0.01 with small changes of the slides' limits, and trades the core's surface for the
  rim's; not kept. Slides also after the first five Taubin steps (before the box and the
  fold check): 0.603 / 0.450, 0.317, but at 40 iterations without the hold pat0002 kept 10
  faces above aspect ratio 10 (none without them). In the first probe (without the blend,
  one slide after the fairing 0.618 / 0.454): slides after every Taubin step 0.671 /
  0.595, slides before each of the four relaxation passes 0.647 / 0.562 with mean aspect
  ratios 1.3-1.4; with a = 0.75 and slides at both points (0.569 / 0.471), no damping
  (Newton steps on the projected gradients alone) 0.615 / 0.483. A crossing search after
  the slides, undoing them around new crossings: the same figures for ~50 ms more.
* Nineteenth session (same figures; 0.623 / 0.453, 0.323 at its start). Before the final
  correction the three are 0.572 / 0.428, 0.287: the correction adds 0.051 / 0.025, 0.036.
  Curve vertices moved in the core's tangent plane toward the umbrella of the enhancing
  label's surface (3 steps of 0.5, at most a quarter voxel, in the box), before the slides:
  0.602 / 0.458, 0.334 (whole tumour 0.360 -> 0.369); 10 steps of 1, half a voxel: 0.593 /
  0.466. The following sheet's first ring moved along the enhancing label's normal to cancel
  its crease at the curve: 0.606 / 0.468, non-enhancing Dice 0.9864 -> 0.9761. Every label's
  and region's surface faired at once, implicitly (``(B^T B + a I) x = a x``, B the stacked
  uniform umbrellas of each closed surface), after the slides: a = 1 0.625 / 0.470 (pat0002's
  necrosis Dice 0.911), a = 10 0.618 / 0.460. Correction weights x 0.3 on the curves and x 0.6
  one ring away: 0.627 / 0.451. One Newton step of the correction after every Taubin
  iteration: 0.623 / 0.454, 0.314, lower mean aspect ratios (pat0002's necrosis 1.161 ->
  1.113) but non-enhancing Dice 0.9864 -> 0.9735, near-flat faces not fewer (pat0001 at 25
  iterations 56.5 -> 76.5) and pat0001 2.5 s instead of 0.9. Slides up to half a voxel in a
  one-voxel box, half their edges, 4 steps: 0.604 / 0.450 with a face of 16.5 on pat0001.
  The split curves' operator rows blended, a x the core's rule + (1 - a) x the enhancing
  tumour's, with the slides: a = 0.7 0.597 / 0.478, 0.335; 0.5 0.579 / 0.504, 0.344; 0
  0.552 / 0.575, 0.377 (the eighteenth session's 0.565 / 0.476 at a = 0.7, from a probe
  not kept, is not reproduced by this blend of the rows); without the volume correction
  (and so without the slides) 0.598 / 0.433, 0.563 / 0.459, 0.538 / 0.489, 0.504 / 0.568
  for a = 1, 0.7, 0.5, 0. More
  iterations saturate: tumour core / enhancing on pat0002 at 15 / 40 / 80 iterations
  0.453 / 0.623, 0.429 / 0.624, 0.425 / 0.624; without the volume correction 0.433 / 0.598,
  0.393 / 0.577, 0.381 / 0.580; marching cubes + Taubin 0.353 / 0.436, 0.299 / 0.413,
  0.272 / 0.509. None kept.
"""

from __future__ import annotations

import numpy as np

from meshsmooth.core.errors import MeshError, ParameterError
from meshsmooth.multilabel.surface import _MID_EDGE_OFFSET, MultiLabelSurface
from meshsmooth.multilabel.volume import _component_points, _correct, _VolumeSystem, label_components, signed_volumes
from meshsmooth.metrics.quality import compute_aspect_ratio, find_self_intersections
from meshsmooth.multilabel.flips import flip_interface_edges, orient_by_label
from meshsmooth.core.kernels import build_adjacency

__all__ = ["INTERFACE", "CURVE", "CORNER", "PLACEMENTS", "classify_vertices",
           "build_multilabel_operator", "region_sheets", "place_vertices", "smooth_multilabel"]

INTERFACE, CURVE, CORNER = 0, 1, 2

PLACEMENTS = ("corners", "surface_nets")

# Constrained-smoothing placement as VTK SurfaceNets3D does it (its defaults: 16
# iterations, relaxation factor 0.5), each vertex held in the voxel-sized cube
# centred on its starting lattice position.
_PLACEMENT_ITERATIONS = 16
_PLACEMENT_STEP = 0.5
_PLACEMENT_HALF_WIDTH = 0.5  # voxels

# Flip rounds per pass: on BraTS the first round makes >99% of the flips (7673 then
# 11, then none); what a round leaves is picked up by the next pass.
_FLIP_ROUNDS = 1
# Where flips left crossings: rings around the crossing faces kept unflipped and unrelaxed.
_FREEZE_RINGS = 3
# Tries with flips frozen there, each freezing also the rings around the crossings the one
# before left, before the flips are dropped (BraTS pat0001 with 3 % label noise: the first
# try left crossings, the third none; mean aspect ratio 1.304 with the flips dropped, 1.157).
_FREEZE_TRIES = 3
# Of the results with and without flips the one kept has the fewest crossings, then the fewest
# faces of aspect ratio above this, then the lowest mean aspect ratio (_result_key).
_SELECT_AR = 100.0
# Curvature fairing after the Taubin steps (fair_steps): step factor and largest move per
# pass, in voxels. Measured on BraTS pat0001 / pat0002 with the regions (curvature sigma of
# the tumour core, whole tumour, edema; the lowest Dice), 0 / 3 / 5 / 8 passes: tumour core
# 0.394 / 0.527 -> 0.372 / 0.494 -> 0.364 / 0.483 -> 0.357 / 0.474; whole tumour
# 0.406 / 0.443 -> 0.380 / 0.396 -> 0.371 / 0.377 -> 0.362 / 0.356; edema 0.437 / 0.467 ->
# 0.411 / 0.423 -> 0.402 / 0.407 -> 0.393 / 0.390; pat0002's necrosis (163 voxels) Dice
# 0.967 -> 0.956 -> 0.938 -> 0.927. Every label lower at 3 passes. Without a cap, 20 passes
# folded faces (mean aspect ratio 800 on pat0001's necrosis).
_FAIR_STEP = 0.3
_FAIR_CAP = 0.03
# Volume-correction weight per rank of the region a vertex bounds (region_sheets): with the
# three BraTS regions 0.6 ** 3 on the tumour core's surface, 1 inside every region. Measured
# on BraTS pat0001 / pat0002 with the curve rule (curvature sigma of the tumour core; of the
# enhancing label, which pays for it; the largest distance of a vertex from the voxel
# boundary): 1 (no weights) 0.410 / 0.561, 0.477 / 0.650, 0.95 / 0.74 mm; 0.7 0.398 / 0.536,
# 0.481 / 0.663; 0.6 0.394 / 0.527, 0.482 / 0.667 (the enhancing label's mean aspect ratio
# on pat0002 1.172 -> 1.192), 0.95 / 0.89 mm; 0.5 0.389 / 0.519, but 1.13 mm on pat0002
# (more than a voxel); 0.3 0.381 / 0.508. Without regions: 0.461 / 0.603, 0.485 / 0.634,
# 0.95 / 0.69 mm.
_CORRECTION_BASE = 0.6
# Sliding the curves a region splits (_slide_split_curves): Newton steps and their
# Levenberg-Marquardt damping; the largest slide of a curve vertex (voxels), as a share of
# its edges, and its box around its voxel corner (half-width, voxels); rounds of undoing
# slides that fold triangles, before giving them all up; the share of a slide
# the interface vertices 1, 2, 3 rings away follow with.
_SLIDE_STEPS = 2
_SLIDE_DAMPING = 1.0
_SLIDE_CAP = 0.25
_SLIDE_EDGE_SHARE = 0.3
_SLIDE_BOX = 0.5
_SLIDE_UNDO_TRIES = 3
_SLIDE_RINGS = (0.7, 0.4, 0.15)


def _pair_ids(face_labels):
    lo = face_labels.min(axis=1)
    hi = face_labels.max(axis=1)
    base = int(face_labels.max()) + 1
    return lo * base + hi, base


def _unique_edges(faces, n_vertices):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n_vertices + np.maximum(e[:, 0], e[:, 1])
    ukey, inv = np.unique(key, return_inverse=True)
    edges = np.stack([ukey // n_vertices, ukey % n_vertices], axis=1)
    return edges, inv.ravel()


def _spread(index, values, size):
    """Smallest and largest of ``values`` per ``index`` (empty slots: +-1)."""
    lo = np.full(size, np.iinfo(np.int64).max)
    hi = np.full(size, -1, np.int64)
    np.minimum.at(lo, index, values)
    np.maximum.at(hi, index, values)
    return lo, hi


def classify_vertices(faces: np.ndarray, face_labels: np.ndarray, n_vertices: int) -> dict:
    """Classify vertices of a multi-label surface as interface, curve or corner.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
    n_vertices : int

    Returns
    -------
    dict
        ``kind`` (n,) int8 (``INTERFACE`` 0, ``CURVE`` 1, ``CORNER`` 2),
        ``edges`` (e, 2) int (unique, sorted), ``junction_edge`` (e,) bool (faces of
        two or more label pairs meet there), ``n_labels`` (n,) int (distinct labels
        around each vertex; counted exactly where it is above 2, else 2 or 0).
    """
    faces = np.asarray(faces, np.int64)
    fl = np.asarray(face_labels, np.int64)
    n = int(n_vertices)
    pid, _ = _pair_ids(fl)
    lo, hi = _spread(faces.ravel(), np.repeat(pid, 3), n)
    used = hi >= 0
    multi = used & (lo != hi)
    edges, inv = _unique_edges(faces, n)
    elo, ehi = _spread(inv, np.tile(pid, 3), len(edges))
    junction = elo != ehi
    valence = np.bincount(edges[junction].ravel(), minlength=n)
    n_labels = np.where(used, 2, 0)
    # Exact label counts only where several label pairs meet (a few percent of vertices).
    fm = np.flatnonzero(multi[faces].any(axis=1))
    corner_v = faces[fm].ravel()
    keep = multi[corner_v]
    base = int(fl.max()) + 1
    vl = np.unique(np.concatenate([corner_v[keep] * base + np.repeat(fl[fm, 0], 3)[keep],
                                   corner_v[keep] * base + np.repeat(fl[fm, 1], 3)[keep]]))
    n_labels[multi] = np.bincount(vl // base, minlength=n)[multi]
    kind = np.full(n, INTERFACE, np.int8)
    kind[multi] = CURVE
    kind[multi & ((n_labels >= 4) | (valence != 2))] = CORNER
    kind[~used] = CORNER  # unused vertices never move
    return {"kind": kind, "edges": edges, "junction_edge": junction, "n_labels": n_labels}


def build_multilabel_operator(faces: np.ndarray, face_labels: np.ndarray, n_vertices: int, *,
                              w_cross: float = 0.3, classes: dict | None = None, adjacency=None,
                              sheets: dict | None = None):
    """Sparse umbrella operator ``L = D^-1 W - I`` restricted by vertex class.

    Rows of corner vertices are zero (they stay fixed), except those of corners that
    move on a region's surface (``sheets``). The neighbours come from
    ``faces``; the vertex classes and junction edges from ``classes``.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
    n_vertices : int
    w_cross : float, default: 0.3
        Weight of a curve vertex's off-curve neighbours.
    classes : dict, optional
        From :func:`classify_vertices`, for ``faces`` or for faces that differ
        from them only by flips inside interfaces (those keep every vertex's
        class and every junction edge, so one classification serves all passes).
    adjacency : (indptr, indices), optional
        :func:`meshsmooth.core.kernels.build_adjacency` of these very ``faces``, where
        the caller has it (else built here).
    sheets : dict, optional
        From :func:`region_sheets`: the sheet each junction curve does not follow
        (its off-curve neighbours there get weight 0, those on the two other
        sheets weight 1, in place of ``w_cross``), and the corners that move on a
        region's surface (weight 1 for their neighbours on it).

    Returns
    -------
    L : scipy.sparse.csr_matrix, shape (n, n)
    classes : dict
        From :func:`classify_vertices`, with ``junction_keys`` (sorted
        ``a * n + b``, ``a < b``, of the junction edges) added; pass it back in
        for the next faces.
    """
    cls = classes if classes is not None else classify_vertices(faces, face_labels, n_vertices)
    n = int(n_vertices)
    if "junction_keys" not in cls:
        je = cls["edges"][cls["junction_edge"]]
        cls = {**cls, "junction_keys": np.sort(je[:, 0].astype(np.int64) * n + je[:, 1])}
    indptr, indices = adjacency if adjacency is not None else build_adjacency(faces, n)[:2]
    return _umbrella_matrix(indptr, indices, cls, w_cross, sheets, faces), cls


def _umbrella_matrix(indptr, indices, classes, w_cross, sheets, faces):
    """The operator's CSR matrix from an adjacency (:func:`build_multilabel_operator`)."""
    from scipy.sparse import csr_matrix

    from meshsmooth.multilabel._kernels import umbrella_rows

    n = len(indptr) - 1
    ptr, cols, vals = umbrella_rows(indptr, indices, classes["kind"], classes["junction_keys"], w_cross,
                                    **_sheet_arrays(sheets, faces))
    return csr_matrix((vals, cols.astype(np.int32), ptr), shape=(n, n))


def _sheet_arrays(sheets, faces):
    if sheets is None:
        return {}
    return {"vertex_pair": sheets["vertex_pair"], "internal_pair": sheets["internal_pair"],
            "corner_keys": _corner_keys(faces, sheets)}


def _is_count(value) -> bool:
    """Whether ``value`` is a whole number >= 0 (not a bool; text, None and NaN are not)."""
    try:
        return not isinstance(value, (bool, np.bool_)) and int(value) == value >= 0
    except (TypeError, ValueError):
        return False


def _check_regions(regions):
    """``regions`` as a tuple of sorted label tuples (empty ones dropped), or ParameterError."""
    if regions is None:
        return ()
    if isinstance(regions, (str, bytes)) or not hasattr(regions, "__iter__"):
        raise ParameterError(f"regions must be a sequence of label sets (e.g. [[1, 3, 4], [1, 2, 3, 4]]), "
                             f"got {regions!r}")
    out = []
    for r in regions:
        if isinstance(r, (str, bytes)) or not hasattr(r, "__iter__"):
            raise ParameterError(f"each region must be a collection of integer labels, got {r!r}")
        vals = []
        for v in r:
            if not _is_count(v):
                raise ParameterError(f"region labels must be integers >= 0, got {v!r} in {r!r}")
            vals.append(int(v))
        vals = tuple(sorted(set(vals)))
        if vals and vals not in out:
            out.append(vals)
    return tuple(out)


def region_sheets(faces: np.ndarray, face_labels: np.ndarray, kind: np.ndarray, regions) -> dict:
    """Which sheet each junction curve leaves behind, and how freely each vertex may
    move in the volume correction, from composite regions in priority order.

    Three labels meet at a curve vertex, so three sheets (label pairs) do. The
    first region of ``regions`` that holds one or two of the three labels splits
    them: two sheets are that region's boundary, the third (between the two labels
    on the same side) lies inside or outside it. The curve is then smoothed as a
    vertex of the region's boundary (see :func:`build_multilabel_operator`), so the
    region's surface has no crease along the curves of the labels inside it; the
    third sheet follows. A curve no region splits keeps the ``w_cross`` rule. A corner
    moves on the surface of the first region with a face at it, where those faces make
    one closed fan around it (:func:`_corner_regions`); else it stays.

    The volume correction weighs each vertex by ``_CORRECTION_BASE ** c`` (0.6) in its
    minimum-norm step, ``c`` the rank of the first region whose boundary passes through
    the vertex (``len(regions)`` for the first, ..., 1 for the last; 0 for none): the
    labels inside a region trade volume across their shared sheets before its own
    surface moves.

    Parameters
    ----------
    faces : (m, 3) int
    face_labels : (m, 2) int
    kind : (n,) int8
        Vertex classes (:func:`classify_vertices`).
    regions : sequence of label tuples
        Priority order, first kept smoothest.

    Returns
    -------
    dict
        ``vertex_pair`` (n,) int64: label-pair id of each interface vertex (-1 elsewhere);
        ``internal_pair`` (n,) int64: per curve vertex the pair id of the sheet it does not
        follow (-1: no region splits its labels); ``weights`` (n,) float, in (0, 1],
        the volume correction's vertex weights; ``split_curves`` (int), curve vertices
        a region splits; ``corner_region`` (n,) int64, the region each corner moves on
        (-1: held); ``region_boundary`` (regions, m) bool, the faces bounding each
        region; ``free_corners`` (int); ``split_region`` (n,) int64, the rank of the
        region that splits each curve vertex (-1: none); ``face_pair`` (m,) int64, each
        face's label-pair id (the ids of ``internal_pair``).
    """
    faces = np.asarray(faces, np.int64)
    fl = np.asarray(face_labels, np.int64)
    n = len(kind)
    pid, base = _pair_ids(fl)
    lo, hi = _spread(faces.ravel(), np.repeat(pid, 3), n)
    vertex_pair = np.where((hi >= 0) & (lo == hi) & (kind == INTERFACE), lo, -1)
    internal = np.full(n, -1, np.int64)
    weights = np.ones(n)
    if not regions:
        return {"vertex_pair": vertex_pair, "internal_pair": internal, "weights": weights, "split_curves": 0,
                "split_region": np.full(n, -1, np.int64), "face_pair": pid,
                "corner_region": np.full(n, -1, np.int64), "region_boundary": np.zeros((0, len(fl)), bool),
                "free_corners": 0}
    # The three labels of every curve vertex, sorted.
    curve = np.flatnonzero(kind == CURVE)
    is_curve = np.zeros(n, bool)
    is_curve[curve] = True
    fv = faces.ravel()
    sel = is_curve[fv]
    fi = np.repeat(np.arange(len(faces)), 3)[sel]
    keys = np.unique(np.concatenate([fv[sel] * base + fl[fi, 0], fv[sel] * base + fl[fi, 1]]))
    owner, lab = keys // base, keys % base
    count = np.bincount(owner, minlength=n)
    three = curve[count[curve] == 3]
    start = np.searchsorted(owner, three)
    labs = np.stack([lab[start], lab[start + 1], lab[start + 2]], axis=1)
    todo = np.ones(len(three), bool)
    split_region = np.full(n, -1, np.int64)
    for rank, region in enumerate(regions):
        inside = np.isin(labs, region)
        k = inside.sum(axis=1)
        hit = todo & ((k == 1) | (k == 2))
        # The two labels on the same side of the region: inside if two are, else outside.
        same = inside == (k == 2)[:, None]
        pick = np.sort(np.where(same, labs, np.iinfo(np.int64).max), axis=1)[:, :2]
        internal[three[hit]] = pick[hit, 0] * base + pick[hit, 1]
        split_region[three[hit]] = rank
        todo &= ~hit
    cost = np.zeros(len(fl))
    boundary = np.zeros((len(regions), len(fl)), bool)
    for rank, region in enumerate(regions):
        inside = np.isin(fl, region)
        boundary[rank] = inside[:, 0] ^ inside[:, 1]
        cost = np.maximum(cost, np.where(boundary[rank], len(regions) - rank, 0))
    vcost = np.zeros(n)
    np.maximum.at(vcost, faces.ravel(), np.repeat(cost, 3))
    weights = _CORRECTION_BASE ** vcost
    corner_region = _corner_regions(faces, fl, kind, regions, boundary)
    return {"vertex_pair": vertex_pair, "internal_pair": internal, "weights": weights,
            "split_curves": int(np.count_nonzero(internal >= 0)),
            "split_region": split_region, "face_pair": pid,
            "corner_region": corner_region, "region_boundary": boundary,
            "free_corners": int(np.count_nonzero(corner_region >= 0))}


def _corner_regions(faces, face_labels, kind, regions, boundary):
    """Per vertex, the index of the region whose surface each corner moves on (-1: none).

    A corner's region is the first one with a face of its surface at the corner; the
    corner moves (as a vertex of that surface, :func:`_corner_keys`) only where those
    faces make one closed fan around it, a disk of the region's surface, so the corner
    is a regular point of it. Faces are oriented out of the region
    (``boundary[r]``: which face rows bound region ``r``).
    """
    n = len(kind)
    out = np.full(n, -1, np.int64)
    fi, slot = np.nonzero(kind[faces] == CORNER)
    if not len(fi):
        return out
    corner = faces[fi, slot]
    undecided = np.ones(n, bool)
    for r, region in enumerate(regions):
        on = boundary[r][fi] & undecided[corner]
        c, f, s = corner[on], fi[on], slot[on]
        undecided[c] = False  # the first region with a face at the corner decides
        if not len(c):
            continue
        # The fan's edges, opposite the corner, in the order of faces oriented out of the
        # region: a closed disk is one cycle, each neighbour once a tail and once a head.
        tail, head = faces[f, (s + 1) % 3], faces[f, (s + 2) % 3]
        flip = ~np.isin(face_labels[f, 0], region)
        tail, head = np.where(flip, head, tail), np.where(flip, tail, head)
        tkey, hkey = c * n + tail, c * n + head
        cand = np.unique(c)
        bad = np.zeros(n, bool)
        tk, tcount = np.unique(tkey, return_counts=True)
        hk, hcount = np.unique(hkey, return_counts=True)
        bad[tk[tcount > 1] // n] = True
        bad[hk[hcount > 1] // n] = True
        if len(tk) != len(hk) or np.any(tk != hk):
            mism = np.setxor1d(tk, hk)
            bad[mism // n] = True
        fan = np.bincount(c, minlength=n)
        bad[cand[fan[cand] < 3]] = True
        ok = ~bad[c]
        if np.any(ok):
            from scipy.sparse import coo_matrix
            from scipy.sparse.csgraph import connected_components

            keys = np.unique(tkey[ok])
            a, b = np.searchsorted(keys, tkey[ok]), np.searchsorted(keys, hkey[ok])
            graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(len(keys), len(keys)))
            _, comp = connected_components(graph, directed=False)
            cycles = np.bincount(np.unique(keys // n * len(keys) + comp) // len(keys), minlength=n)
            bad[cand[cycles[cand] != 1]] = True
        good = cand[~bad[cand]]
        out[good] = r
    return out


def _corner_keys(faces, sheets):
    """Sorted ``c * n + j`` of each corner ``c`` that moves on a region's surface and
    each of its neighbours ``j`` on that surface, for these ``faces`` (rows as in
    :func:`region_sheets`; flips inside interfaces change the neighbours, not the fans)."""
    corner_region = sheets["corner_region"]
    n = len(corner_region)
    r = corner_region[faces]
    fi, slot = np.nonzero(r >= 0)
    if not len(fi):
        return np.empty(0, np.int64)
    on = sheets["region_boundary"][r[fi, slot], fi]
    fi, slot = fi[on], slot[on]
    c = faces[fi, slot]
    keys = np.concatenate([c * n + faces[fi, (slot + 1) % 3], c * n + faces[fi, (slot + 2) % 3]])
    return np.unique(keys)


def _operator_after_flips(adjacency, old_faces, faces, n, *, w_cross, classes, sheets=None):
    """:func:`build_multilabel_operator` for ``faces``, which differ from ``old_faces``
    by flips inside interfaces; ``adjacency`` ``(indptr, indices)`` of ``old_faces``
    (None: build it). Returns ``(L, adjacency of faces)``: the rows of the flipped
    faces' vertices are rebuilt (compiled), else the whole adjacency."""
    from meshsmooth.multilabel._kernels import adjacency_after_flips

    adj = None if adjacency is None else adjacency_after_flips(*adjacency, old_faces, faces)
    if adj is None:
        adj = build_adjacency(faces, n)[:2]
    return _umbrella_matrix(*adj, classes, w_cross, sheets, faces), adj


def place_vertices(surface: MultiLabelSurface, *, iterations: int = _PLACEMENT_ITERATIONS,
                   step: float = _PLACEMENT_STEP, half_width: float = _PLACEMENT_HALF_WIDTH,
                   classes: dict | None = None) -> np.ndarray:
    """Surface-nets vertex placement: constrained smoothing of the voxel staircase.

    Each of ``iterations`` steps moves every vertex ``step`` of the way to the
    average of its neighbours (interface vertices over all neighbours, junction-curve
    vertices over their two curve neighbours only, corners not at all), then clamps
    it, in voxel coordinates, to the axis-aligned cube of half-width ``half_width``
    voxels centred on its position in ``surface.staircase_vertices``.

    Parameters
    ----------
    surface : MultiLabelSurface
        Not modified; needs ``meta['affine']`` (the cropped grid's voxel-to-world).
    iterations : int, default: 16
        >= 0.
    step : float, default: 0.5
        Relaxation factor, in (0, 1].
    half_width : float, default: 0.5
        Clamp half-width in voxels, >= 0 (0.5: the cube centred on the starting
        corner, which touches the centres of the voxels around it).
    classes : dict, optional
        From :func:`classify_vertices` for ``surface.faces``.

    Returns
    -------
    (n, 3) float
        New vertex positions, world mm (RAS).

    Raises
    ------
    ParameterError
        A parameter out of range, or a surface without an affine.
    """
    if int(iterations) != iterations or iterations < 0:
        raise ParameterError(f"placement iterations must be an integer >= 0, got {iterations!r}")
    if not 0.0 < step <= 1.0:
        raise ParameterError(f"placement step must be in (0, 1], got {step!r}")
    if not half_width >= 0.0:
        raise ParameterError(f"placement half_width must be >= 0 voxels, got {half_width!r}")
    aff = surface.meta.get("affine")
    if aff is None:
        raise ParameterError("surface-nets placement needs the grid affine in surface.meta['affine']; "
                             "got a surface without one")
    aff = np.asarray(aff, np.float64)
    lap, _ = build_multilabel_operator(surface.faces, surface.face_labels, surface.n_vertices,
                                       w_cross=0.0, classes=classes)
    a_inv = np.linalg.inv(aff)
    start = surface.staircase_vertices @ a_inv[:3, :3].T + a_inv[:3, 3]
    lo, hi = start - half_width, start + half_width
    # Smoothing in voxel coordinates: the umbrella average commutes with the affine.
    y0 = surface.vertices @ a_inv[:3, :3].T + a_inv[:3, 3]
    y = y0.copy()
    for _ in range(int(iterations)):
        y += step * (lap @ y)
        np.clip(y, lo, hi, out=y)
    # Back as a displacement, so vertices that did not move keep their exact position.
    return surface.vertices + (y - y0) @ aff[:3, :3].T


# What smooth_multilabel derives from a surface's topology alone (oriented faces,
# vertex classes, components, volume targets, movable vertices), kept for the last
# few surfaces: the app smooths one extracted surface again for every slider change.
_TOPOLOGY_CACHE: dict = {}
_TOPOLOGY_CACHE_SIZE = 4


def _fingerprint(surface) -> int:
    """Checksum of everything the topology data depends on (catches in-place edits).

    CRC-32 over the arrays' bytes, dtypes and shapes: it only guards a cache entry
    already keyed by the surface object, and is 2.5x faster than SHA-1 here (3 ms
    vs 8.5 ms on BraTS pat0001's 9.5 MB), a slider change's share of its time.
    """
    import zlib

    crc = 0
    aff = surface.meta.get("affine")
    for a in (surface.faces, surface.face_labels, surface.staircase_faces, surface.staircase_vertices,
              np.zeros(0) if aff is None else np.asarray(aff, np.float64)):
        a = np.ascontiguousarray(a)
        crc = zlib.crc32(str((a.dtype.str, a.shape)).encode(), crc)
        crc = zlib.crc32(memoryview(a).cast("B"), crc)
    return crc


def _topology(surface: MultiLabelSurface) -> dict:
    """Parameter-independent data of ``surface`` for smoothing, cached per surface.

    Its faces are wound out of their smaller label (:func:`orient_by_label`): the
    flips need one winding per interface, and so do the relaxation and the fairing,
    which sum face normals at each vertex (seventeenth session: the smoothing without
    flips used the rows as given, wound out of either label). The volume targets,
    components and movable vertices do not change with flips inside interfaces (each
    face keeps its labels, its components and a component its vertex set), so they
    are computed once here. Treat the returned arrays as read-only.
    """
    import weakref

    key = id(surface)
    fp = _fingerprint(surface)
    hit = _TOPOLOGY_CACHE.get(key)
    if hit is not None and hit[0]() is surface and hit[1] == fp:
        return hit[2]
    faces, face_labels = orient_by_label(surface.faces, surface.face_labels)
    stair_faces, _ = orient_by_label(surface.staircase_faces, surface.face_labels)
    n = surface.n_vertices
    cls = _classify_for_smoothing(faces, face_labels, n)
    je = cls["junction_edges"]
    comp = label_components(faces, face_labels, n)
    copies = _contact_copies(surface)
    data = {
        "faces": faces, "face_labels": face_labels, "staircase_faces": stair_faces, "classes": cls,
        "curve_ends": _curve_ends(cls["kind"], je, n), "components": comp,
        "targets": signed_volumes(surface.staircase_vertices, stair_faces, comp["face_component"],
                                  comp["n_components"]),
        "contact_copies": copies,
        "movable": _away_from_contacts(surface, comp["face_component"], comp["n_components"], copies),
    }

    def _drop(ref, key=key):
        entry = _TOPOLOGY_CACHE.get(key)
        if entry is not None and entry[0] is ref:
            del _TOPOLOGY_CACHE[key]

    while len(_TOPOLOGY_CACHE) >= _TOPOLOGY_CACHE_SIZE:
        del _TOPOLOGY_CACHE[next(iter(_TOPOLOGY_CACHE))]
    _TOPOLOGY_CACHE[key] = (weakref.ref(surface, _drop), fp, data)
    return data


def _classify_for_smoothing(faces, face_labels, n):
    """What smoothing needs of :func:`classify_vertices`: ``kind``, ``n_labels``,
    ``junction_edges`` (e, 2) (``a < b``, sorted) and their ``junction_keys``
    (``a * n + b``); compiled where numba is available, same values."""
    from meshsmooth.multilabel._kernels import vertex_classes

    pid, _ = _pair_ids(np.asarray(face_labels, np.int64))
    done = vertex_classes(faces, face_labels, pid, n) if len(faces) else None
    if done is not None:
        kind, n_labels, a, b = done
        je = np.stack([a, b], axis=1)
    else:
        cls = classify_vertices(faces, face_labels, n)
        kind, n_labels, je = cls["kind"], cls["n_labels"], cls["edges"][cls["junction_edge"]]
    return {"kind": kind, "n_labels": n_labels, "junction_edges": je,
            "junction_keys": je[:, 0].astype(np.int64) * n + je[:, 1]}


def _check_params(iterations, lam, mu, w_cross, newton_steps):
    if int(iterations) != iterations or iterations < 0:
        raise ParameterError(f"iterations must be an integer >= 0, got {iterations!r}")
    if not 0.0 < lam < 1.0:
        raise ParameterError(f"lam must be in (0, 1), got {lam!r}")
    if not -1.0 < mu < -lam:
        raise ParameterError(f"mu must be in (-1, -lam) = (-1, {-lam:g}), got {mu!r}")
    if not 0.0 <= w_cross <= 1.0:
        raise ParameterError(f"w_cross must be in [0, 1], got {w_cross!r}")
    if int(newton_steps) != newton_steps or newton_steps < 0:
        raise ParameterError(f"newton_steps must be an integer >= 0, got {newton_steps!r}")


def smooth_multilabel(surface: MultiLabelSurface, *, iterations: int = 15, lam: float = 0.5,
                      mu: float = -0.53, w_cross: float = 0.3, preserve_volume: bool = True,
                      newton_steps: int = 6, relax_iterations: int = 4, flip_edges: bool = True,
                      passes: int = 3, placement: str = "corners",
                      operator=None, regions=None, fair_passes: int = 3,
                      hold_voxels: float = 0.5) -> MultiLabelSurface:
    """Smooth a conforming multi-label surface, keeping every component's voxel volume.

    Steps: ``iterations`` Taubin iterations on the cuberille's own triangles (of
    more than five: relaxation and one round of flips after the first five), every
    vertex held within ``hold_voxels`` of where it started; ``fair_passes``
    curvature-fairing passes; ``relax_iterations`` tangential relaxation steps, then
    (when ``flip_edges``) ``passes`` times: Delaunay flips of the edges inside every
    interface (:func:`meshsmooth.multilabel.flips.flip_interface_edges`) and
    ``relax_iterations`` relaxation steps on the new triangles; last, the volume
    correction, and the local mending of any triangle it folds nearly flat. Flips
    and relaxation move the surface within itself; the flips replace the voxel
    grid's right isosceles triangles by near-equilateral ones once the staircase has
    been rounded, and the Taubin steps after the first flips smooth on those.

    Parameters
    ----------
    surface : MultiLabelSurface
        Not modified.
    iterations : int, default: 15
        Taubin iterations in total (one shrink + one inflate step each), >= 0.
    lam : float, default: 0.5
        Shrink factor, in (0, 1).
    mu : float, default: -0.53
        Inflate factor, in (-1, -lam).
    w_cross : float, default: 0.3
        Weight, in [0, 1], of the off-curve (cross-label) neighbours of a
        junction-curve vertex; see the module notes.
    preserve_volume : bool, default: True
        Restore the voxel volume of every connected component of every label
        (Newton steps on the exact volume constraints).
    newton_steps : int, default: 6
    relax_iterations : int, default: 4
        Tangential relaxation steps after Taubin and after each flip pass: the umbrella displacement
        projected on each interface vertex's tangent plane (on the curve tangent at
        junction-curve vertices), which evens out triangles without moving the
        surface across itself; 0 turns it off.
    flip_edges : bool, default: True
        Delaunay edge flips inside interfaces after smoothing.
        The result then has new ``faces`` (same rows, labels and components);
        ``staircase_faces`` keeps the voxel-boundary triangulation.
    passes : int, default: 3
        Rounds of flips + relaxation, >= 1.
    placement : {"corners", "surface_nets"}, default: "corners"
        Where vertices start: at their voxel-boundary (cuberille) positions, or
        moved off the staircase by :func:`place_vertices` (clamped to 1 voxel).
    operator : scipy.sparse matrix, optional
        A Laplacian from :func:`build_multilabel_operator` for the same faces and
        ``w_cross``, to reuse across calls. Only used with ``flip_edges=False``
        (flips change the faces, so the operator is rebuilt after them); it also
        turns the relaxation off.
    regions : sequence of label collections, optional
        Composite regions (e.g. BraTS tumour core ``(1, 3, 4)``, whole tumour
        ``(1, 2, 3, 4)``, enhancing tumour ``(4,)``), first kept smoothest. A
        junction curve that the first region holding one or two of its three labels
        splits is smoothed as part of that region's surface, and the volume
        correction moves the sheets inside a region before its surface (see
        :func:`region_sheets`). Default none: every curve follows the ``w_cross``
        rule and every vertex moves alike in the correction.
    fair_passes : int, default: 3
        Curvature-fairing passes after the Taubin steps, >= 0 (0 turns it off):
        each interface vertex moves along its normal toward a mean curvature equal
        to its 1-ring average, at most 0.03 voxel a pass
        (:func:`meshsmooth.multilabel._kernels.fair_steps`). It evens out the
        curvature the Taubin steps leave at the scale of single vertices; curve and
        corner vertices are not moved. Not with ``operator``.
    hold_voxels : float, default: 0.5
        During the Taubin steps every vertex stays in the box of this half-width, in
        voxels (along the volume's own axes), around its starting position: with 0.5,
        the cube between the eight voxel centres around its voxel corner, as in
        constrained surface nets (Gibson 1998). It keeps small labels on their voxels
        while the flips after the first five iterations smooth more (BraTS: every
        label's curvature spread lower or within 0.001, its Dice higher or within
        0.001; see the module notes), but it also keeps some of the terraces of large,
        gently curved surfaces smoothed for 40 or more iterations, where 0 (off) is
        better. In [0, 10].

    Returns
    -------
    MultiLabelSurface
        New vertex positions (world mm); ``meta['smoothing']`` holds the parameters,
        vertex-class counts, the number of flips and the volume-correction record
        (residual, crossing repair, ``slivers_mended`` where near-flat faces were).
    """
    if not isinstance(surface, MultiLabelSurface):
        raise ParameterError(f"surface must be a MultiLabelSurface (from extract_multilabel_surface), "
                             f"got {type(surface).__name__}")
    _check_params(iterations, lam, mu, w_cross, newton_steps)
    if int(passes) != passes or passes < 1:
        raise ParameterError(f"passes must be an integer >= 1, got {passes!r}")
    if int(relax_iterations) != relax_iterations or relax_iterations < 0:
        raise ParameterError(f"relax_iterations must be an integer >= 0, got {relax_iterations!r}")
    if not isinstance(flip_edges, (bool, np.bool_)):
        raise ParameterError(f"flip_edges must be true or false, got {flip_edges!r}")
    if placement not in PLACEMENTS:
        raise ParameterError(f"placement must be one of {list(PLACEMENTS)}, got {placement!r}")
    if not _is_count(fair_passes):
        raise ParameterError(f"fair_passes must be an integer >= 0, got {fair_passes!r}")
    numeric = isinstance(hold_voxels, (int, float, np.integer, np.floating))
    if isinstance(hold_voxels, (bool, np.bool_)) or not numeric or not 0 <= float(hold_voxels) <= 10:
        raise ParameterError(f"hold_voxels must be a number in [0, 10] (voxels; 0 turns the hold off), "
                             f"got {hold_voxels!r}")
    regions = _check_regions(regions)
    common = dict(iterations=iterations, lam=lam, mu=mu, w_cross=w_cross, preserve_volume=preserve_volume,
                  newton_steps=newton_steps, relax_iterations=relax_iterations, passes=passes,
                  placement=placement, regions=regions, fair_passes=int(fair_passes),
                  hold_voxels=float(hold_voxels))
    out, pairs, n_flips = _smooth_once(surface, flip_edges=flip_edges, operator=operator, **common)
    if not (pairs and n_flips):
        return out
    # On noisy label maps flips and relaxation next to labels that touch at an edge or a
    # corner can fold the surface through a sheet it touches, beyond what blending back
    # toward the staircase undoes. Again with no flip or relaxation within a few rings of
    # the faces that still cross, the frozen set growing around the crossings each try
    # leaves (up to _FREEZE_TRIES tries), and with no flips at all; kept: the fewest
    # crossings, then the fewest faces of aspect ratio above _SELECT_AR (where the crossing
    # repair put flipped faces back on the staircase, a face can lie flat along a split
    # edge), then the lowest mean aspect ratio (_result_key).
    left = len(pairs)
    best, best_key = out, _result_key(out, pairs)
    frozen = np.zeros(out.n_vertices, bool)
    for attempt in range(1, _FREEZE_TRIES + 1):
        frozen |= _around_pairs(out.faces, pairs, out.n_vertices, rings=_FREEZE_RINGS)
        out, pairs, _ = _smooth_once(surface, flip_edges=True, operator=None, frozen=frozen, **common)
        key = _result_key(out, pairs)
        if key < best_key:
            best, best_key = out, key
            best.meta["smoothing"]["flips_frozen"] = {"crossings_with_flips": int(left),
                                                      "frozen_vertices": int(frozen.sum()), "tries": attempt}
        if not pairs:
            break
    plain, pairs_plain, _ = _smooth_once(surface, flip_edges=False, operator=None, mend_flips=True, **common)
    if _result_key(plain, pairs_plain) < best_key:
        plain.meta["smoothing"]["flips_dropped"] = {"crossings_with_flips": int(left), "edge_flips": int(n_flips)}
        return plain
    return best


def _result_key(surface, pairs) -> tuple:
    """How a smoothing result ranks against another (lower is better): its crossing face
    pairs, then its faces of aspect ratio above ``_SELECT_AR`` (or of zero area), then its
    mean aspect ratio over the others."""
    ar = compute_aspect_ratio(surface.vertices, surface.faces)
    ok = ar <= _SELECT_AR
    return len(pairs), int(np.count_nonzero(~ok)), float(ar[ok].mean()) if ok.any() else np.inf


def _smooth_once(surface, *, iterations, lam, mu, w_cross, preserve_volume, newton_steps, relax_iterations,
                 flip_edges, passes, placement, operator, regions=(), fair_passes=0, hold_voxels=0.0,
                 frozen=None, mend_flips=False):
    """One run of :func:`smooth_multilabel`'s steps on validated parameters: ``(result,
    the crossing face pairs left, edge flips made)``. ``frozen`` (n,) bool, optional: vertices
    whose faces are not flipped and which relaxation does not move."""
    from dataclasses import replace

    topo = _topology(surface)  # faces wound out of their smaller label, with or without flips
    faces, face_labels, stair_faces = topo["faces"], topo["face_labels"], topo["staircase_faces"]
    if flip_edges:
        operator = None
    n = surface.n_vertices
    x = (place_vertices(surface, classes=topo["classes"]) if placement == "surface_nets"
         else surface.vertices.copy())
    n_flips = 0
    sheets = None
    if regions:
        cache = topo.setdefault("sheets", {})
        if regions not in cache:
            cache[regions] = region_sheets(faces, face_labels, topo["classes"]["kind"], regions)
        sheets = cache[regions]
    if operator is None:
        if "adjacency" not in topo:
            topo["adjacency"] = build_adjacency(faces, n)[:2]
        adjacency = topo["adjacency"]
        # The operator of the surface's own faces depends only on them, w_cross and the regions.
        ops = topo.setdefault("operators", {})
        key = (float(w_cross), regions)
        if key not in ops:
            while len(ops) >= 2:  # a w_cross slider: keep the last two (5 MB each on BraTS)
                del ops[next(iter(ops))]
            ops[key] = build_multilabel_operator(faces, face_labels, n, w_cross=w_cross,
                                                 classes=topo["classes"], adjacency=adjacency, sheets=sheets)
        lap, cls = ops[key]
        kinds = cls["kind"]
    else:
        lap, kinds = operator, None
    flip_labels = relax_kinds = None
    if frozen is not None and kinds is not None:
        # No flip of an edge with a frozen vertex on its two faces (a face touching one
        # gets labels of its own, so no pair matches), no relaxation of frozen vertices.
        touch = np.flatnonzero(frozen[faces].any(axis=1))
        flip_labels = face_labels.copy()
        flip_labels[touch] = -1 - np.arange(len(touch))[:, None]
        relax_kinds = kinds.copy()
        relax_kinds[frozen] = CORNER

    def relax(x):
        if relax_iterations and kinds is not None:
            x = _relax_tangentially(x, lap, faces, face_labels, kinds if relax_kinds is None else relax_kinds,
                                    None, iterations=relax_iterations, ends=topo["curve_ends"])
        return x

    def flip(x):
        nonlocal faces, lap, adjacency, n_flips
        old_faces = faces
        faces, done = flip_interface_edges(x, faces, face_labels if flip_labels is None else flip_labels,
                                           rounds=_FLIP_ROUNDS)
        n_flips += done
        # Flips keep every vertex's class and junction edge; the operator follows the new edges,
        # updated where they changed (none flipped: the operator of the pass before).
        if done:
            lap, adjacency = _operator_after_flips(adjacency, old_faces, faces, n, w_cross=w_cross,
                                                   classes=cls, sheets=sheets)

    # Every vertex is held within hold_voxels of where it started during the Taubin steps;
    # after the first _FLIP_AFTER of them the triangles are relaxed and flipped once, so the
    # rest run on near-equilateral ones (see the module notes).
    hold = {"anchor": x.copy(), "to_voxels": _to_voxels(surface, topo), "half": float(hold_voxels)}
    first = int(iterations)
    if flip_edges and kinds is not None and int(iterations) > _FLIP_AFTER:
        first = _FLIP_AFTER
    x = _taubin_steps(x, lap, lam, mu, first, **hold)
    if first < int(iterations):
        x = relax(x)
        flip(x)
        x = _taubin_steps(x, lap, lam, mu, int(iterations) - first, **hold)
    if fair_passes and kinds is not None:
        from meshsmooth.multilabel._kernels import fair_steps

        interface = kinds == INTERFACE
        x = fair_steps(x, faces, *adjacency, interface, interface if frozen is None else interface & ~frozen,
                       passes=fair_passes, beta=_FAIR_STEP, cap=_FAIR_CAP * _voxel_size(surface, topo))
    if preserve_volume and sheets is not None and kinds is not None and sheets["split_curves"] and _SLIDE_STEPS:
        # The curves a region splits slide within its surface to give back the volume the
        # smoothing moved across them, before relaxation and flips even out the triangles.
        x = _slide_split_curves(x, faces, face_labels, kinds, adjacency, sheets, regions, topo,
                                _voxel_size(surface, topo), anchor=hold["anchor"], to_voxels=hold["to_voxels"],
                                frozen=frozen)
    n_pass = int(passes) if flip_edges else 0
    for i in range(n_pass + 1):
        x = relax(x)
        if i == n_pass:
            break
        flip(x)
    info = {"iterations": int(iterations), "lam": float(lam), "mu": float(mu),
            "w_cross": float(w_cross), "fair_passes": int(fair_passes) if kinds is not None else 0,
            "relax_iterations": int(relax_iterations), "hold_voxels": float(hold_voxels),
            "flip_edges": bool(flip_edges), "passes": int(n_pass), "edge_flips": int(n_flips),
            "placement": placement}
    if regions:
        info["regions"] = [list(r) for r in regions]
        info["region_split_curve_vertices"] = sheets["split_curves"]
        info["region_free_corners"] = sheets["free_corners"]
    if kinds is not None:
        info["vertex_classes"] = {"interface": int(np.sum(kinds == INTERFACE)),
                                  "curve": int(np.sum(kinds == CURVE)),
                                  "corner": int(np.sum(kinds == CORNER))}
    comp, targets, movable = topo["components"], topo["targets"], topo["movable"]
    system = None
    if preserve_volume:
        if "volume_system" not in topo and comp["n_components"]:
            topo["volume_system"] = _VolumeSystem(topo["faces"], comp["face_component"], n,
                                                  comp["n_components"], movable)
        system = topo.get("volume_system")
        if system is not None:
            system = system.with_faces(faces)
    smoothed = x
    x, vinfo, pairs = _correct_without_crossings(x, faces, comp, targets, movable,
                                                 staircase=surface.staircase_vertices,
                                                 contacts=topo["contact_copies"], steps=newton_steps,
                                                 system=system, correct=bool(preserve_volume),
                                                 weights=None if sheets is None else sheets["weights"])
    if preserve_volume and (flip_edges or mend_flips) and kinds is not None and system is not None and not pairs:
        x, faces, mended, sliver_flips = _mend_slivers(
            x, faces, face_labels, face_labels if flip_labels is None else flip_labels,
            kinds if relax_kinds is None else relax_kinds, lap, topo["curve_ends"],
            comp, targets, movable, staircase=surface.staircase_vertices, steps=newton_steps,
            weights=None if sheets is None else sheets["weights"], relax_iterations=relax_iterations)
        if mended:
            n_flips += sliver_flips
            info["edge_flips"] = int(n_flips)
            res = _max_residual(x, faces, comp["face_component"], comp["n_components"], targets)
            vinfo = {**vinfo, "slivers_mended": mended, "sliver_flips": int(sliver_flips), "max_rel_residual": res,
                     "max_move_mm": float(np.linalg.norm(x - smoothed, axis=1).max())}
    key = "volume_correction" if preserve_volume else "crossing_repair"
    if preserve_volume:
        # Specks: components under _SPECK_VOXELS voxels, held at their volume as small bumps or
        # pits (positive targets: a cavity's wall, a shell of its own, has a negative one).
        specks = int(np.count_nonzero((targets > 0) & (targets < (_SPECK_VOXELS - 0.5) * surface.voxel_volume)))
        info[key] = {**vinfo, "components": comp["n_components"], "specks": specks,
                     "speck_voxels": _SPECK_VOXELS}
    else:
        info[key] = vinfo
    # Copies: the cached topology arrays must not be shared with the caller. Where no edge
    # was flipped the triangles are the surface's own, and so are its rows.
    if faces is topo["faces"]:
        out = replace(surface, faces=surface.faces.copy(), face_labels=surface.face_labels.copy(),
                      staircase_faces=surface.staircase_faces.copy())
    else:
        out = replace(surface, faces=faces, face_labels=face_labels.copy(), staircase_faces=stair_faces.copy())
    return out.with_vertices(x, smoothing=info), pairs, n_flips


# Of more Taubin iterations than this, the triangles are relaxed and flipped once after
# this many (fifteenth session; see the module notes).
_FLIP_AFTER = 5

# Components under this many voxels are counted as specks in meta['smoothing']['volume_correction']
# (the run's notes point at min_component_voxels): kept at their voxel volume, they are about half
# of the tumour core's curvature excess over marching cubes + Taubin on BraTS.
_SPECK_VOXELS = 5

# Retries where crossings are left: the first _REVERT_HALVINGS blend the neighbourhood
# of the crossing faces halfway back toward the voxel boundary, the rest put it on it
# (see _correct_without_crossings).
_REVERT_TRIES = 10
_REVERT_HALVINGS = 3
_REVERT_BLEND = 0.5
# A retry is kept only if every component is within this of its voxel volume.
_ACCEPT_RESIDUAL = 1e-9
# Faces of aspect ratio R / (2 r) above this after the volume correction are mended, in up to
# _SLIVER_ROUNDS rounds (see _mend_slivers).
_SLIVER_AR = 8.0
_SLIVER_ROUNDS = 3
# Where a round cannot mend them all together, they are tried cluster by cluster, the
# worst first, in at most this many tries in all (a try: one variant of a round).
_MEND_TRIES = 16


def _voxel_size(surface, topo):
    """The voxel's edge length (mm), the median shortest edge of the staircase triangles
    (right triangles whose legs are voxel edges); cached with the topology."""
    if "voxel_size" not in topo:
        sv, sf = surface.staircase_vertices, topo["staircase_faces"]
        a, b, c = sv[sf[:, 0]], sv[sf[:, 1]], sv[sf[:, 2]]
        # The shortest edge's squared length, then one square root a face (the same
        # numbers as the norms of all three: the root is monotonic and correctly rounded).
        sq = np.minimum(np.minimum(((b - a) ** 2).sum(axis=1), ((c - b) ** 2).sum(axis=1)),
                        ((a - c) ** 2).sum(axis=1))
        topo["voxel_size"] = float(np.median(np.sqrt(sq))) if len(sq) else 1.0
    return topo["voxel_size"]


def _taubin_steps(x, lap, lam, mu, iterations, *, anchor=None, to_voxels=None, half=0.0, backend="auto"):
    """``iterations`` times ``x += lam * (L x)`` then ``x += mu * (L x)``; a new array
    (compiled where numba is available, the same numbers as the scipy products).

    With ``half`` > 0, after every step each vertex is kept in the box of half-width
    ``half`` voxels around its ``anchor`` position ((n, 3) world mm; the box is taken in
    voxel coordinates, ``to_voxels`` the inverse of the affine's 3 x 3 part): a vertex
    that left it is put on it, its displacement clipped axis by axis in voxel units.
    """
    held = half > 0 and anchor is not None
    if iterations and backend != "numpy":
        from meshsmooth.multilabel._kernels import taubin_steps

        csr = lap.tocsr()
        out = taubin_steps(x, csr.indptr, csr.indices, csr.data, lam, mu, iterations,
                           anchor=anchor, to_voxels=to_voxels, half=half if held else 0.0)
        if out is not None:
            return out
    x = x.copy()
    to_world = np.linalg.inv(to_voxels) if held else None
    for _ in range(int(iterations)):
        for f in (lam, mu):
            x += f * (lap @ x)
            if held:
                v = (x - anchor) @ to_voxels.T
                out = (np.abs(v) > half).any(axis=1)
                x[out] = anchor[out] + np.clip(v[out], -half, half) @ to_world.T
    return x


def _to_voxels(surface, topo):
    """(3, 3): world-mm displacements to voxel units, the inverse of the extraction
    affine's 3 x 3 part (``meta['affine']``); without one, 1 / the voxel edge."""
    aff = surface.meta.get("affine")
    if aff is not None:
        lin = np.asarray(aff, np.float64)[:3, :3]
        if np.isfinite(lin).all() and abs(np.linalg.det(lin)) > 0:
            return np.linalg.inv(lin)
    return np.eye(3) / _voxel_size(surface, topo)


def _correct_without_crossings(x, faces, comp, targets, movable, *, staircase, contacts, steps,
                               system=None, correct=True, weights=None):
    """Volume correction that leaves no self-intersections where it can; ``(y, info, pairs)``.

    The correction inflates each component along its normals. Where a collapsed
    speck (a one-voxel inclusion or hole) sits next to another sheet of the
    surface (it touches it at a pinched corner or edge on the voxel grid), the
    re-inflation can push one through the other; freezing the crossing faces does
    not help, since the few other vertices of the speck must then move further.
    The smoothing steps before it can make such crossings too (on noisy label
    maps). The voxel-boundary (staircase) surface has none and every component's
    exact volume, so the neighbourhood of every crossing left (the vertices of the
    crossing faces and one ring around them, a ring more every second try) is
    blended halfway back toward it, ``s + (y - s) / 2``, in the first
    ``_REVERT_HALVINGS`` of ``_REVERT_TRIES`` tries and put on it in the others
    (where two sheets touch on the staircase, at a split edge or corner, any
    offset of both toward each other crosses them, however small; the copies of
    such a contact are kept 1/1000 of an edge apart, :func:`_contacts_apart`).
    Each try goes on from the positions of the one before; the volumes of the
    components it touches are then corrected again by moving only vertices
    within two rings of it; the rest of the surface keeps its corrected
    positions, so only the faces near the retried area are tested for crossings
    again (everywhere, from there, where that local correction cannot hold every
    volume within ``_ACCEPT_RESIDUAL``). Kept: the first try without crossings,
    else the one with the fewest (``info['new_crossings']``) among those that hold
    every volume, and its crossing pairs. ``contacts``: the split copies
    (:func:`_contact_copies`). ``correct=False``: the same without volume correction
    (``comp``, ``targets`` and ``system`` unused). ``weights`` (n,), optional: the
    correction's vertex weights (:func:`region_sheets`).
    """
    fc = comp["face_component"]
    nc = comp["n_components"] if correct else 0

    def residual(y):
        return _max_residual(y, faces, fc, nc, targets)

    if system is None and nc:
        system = _VolumeSystem(faces, fc, len(x), nc, movable)
    if nc:
        y, vinfo = _correct(x, faces, fc, targets, steps=steps, movable=movable, rtol=1e-10,
                            staircase=staircase, system=system, weights=weights)
    else:
        y, vinfo = x, {}
    thorough = bool(vinfo.get("thorough_rescue"))
    pairs = _crossings_at(y, faces, find_self_intersections)
    best = state = (y, {**vinfo, "new_crossings": len(pairs), "reverted_vertices": 0, "attempt": 0}, pairs)
    reverted = np.zeros(len(x), bool)
    apart = None
    for attempt in range(1, _REVERT_TRIES + 1):
        pairs = state[2]
        if not pairs:
            break
        region = _around_pairs(faces, pairs, len(x), rings=1 + (attempt - 1) // 2)
        local = _grow(faces, region, rings=2)
        start = state[0].copy()
        if attempt <= _REVERT_HALVINGS:
            start[region] = staircase[region] + _REVERT_BLEND * (start[region] - staircase[region])
        else:
            if apart is None:
                apart = _contacts_apart(staircase, faces, contacts)
            start[region] = apart[region]
        near = _any_corner(local, faces)
        if nc:
            try:
                y, vinfo = _correct_near(start, faces, fc, nc, targets, movable & local, near, steps=steps,
                                         staircase=staircase, weights=weights)
                local_ok = residual(y) <= _ACCEPT_RESIDUAL
            except MeshError:  # a held component with no movable vertex near
                y, local_ok = start, False
        else:
            y, local_ok = start, True
        if local_ok:
            pairs = _crossings_at(y, faces, find_self_intersections, changed=near)
        else:  # the local correction cannot hold the volumes: correct everywhere from there
            y, vinfo = _correct(y, faces, fc, targets, steps=steps, movable=movable, rtol=1e-10,
                                staircase=staircase, system=system, weights=weights)
            pairs = _crossings_at(y, faces, find_self_intersections)
        thorough |= bool(vinfo.get("thorough_rescue"))
        if residual(y) > _ACCEPT_RESIDUAL:
            break  # the volumes no longer hold: keep the best so far
        reverted |= region
        state = (y, {**vinfo, "new_crossings": len(pairs), "reverted_vertices": int(reverted.sum()),
                     "attempt": attempt}, pairs)
        if len(pairs) < best[1]["new_crossings"]:
            best = state
    info = dict(best[1])
    info.pop("thorough_rescue", None)
    if thorough:
        info["thorough_rescue"] = True  # collapsed specks were pulled back the thorough way
    if nc:
        # Over all components (the retries report only those they held), from the smoothed positions.
        info["max_rel_residual"] = residual(best[0])
        info["max_move_mm"] = float(np.linalg.norm(best[0] - x, axis=1).max()) if len(x) else 0.0
    return best[0], info, best[2]


def _max_residual(y, faces, fc, nc, targets) -> float:
    """Largest relative volume residual ``|V - target| / |target|`` over the ``nc``
    components (face components ``fc``) at positions ``y``; 0 without components."""
    if not nc:
        return 0.0
    return float(np.max(np.abs(_volumes(y, faces, fc, nc) - targets) / np.maximum(np.abs(targets), 1e-12)))


def _correct_near(y, faces, fc, nc, targets, movable, near, *, steps, staircase, weights):
    """The volume correction of only the components with a face in ``near`` (m,) bool,
    moving only the ``movable`` vertices: ``(positions, info)``, as the crossing repair
    and the sliver mending correct locally. Raises MeshError where such a component
    has no movable vertex."""
    held = np.unique(fc[near])
    held = held[held >= 0]
    remap = np.full(nc + 1, -1, np.int64)  # index -1 (background) stays -1
    remap[held] = np.arange(len(held))
    # Only the faces of those components: their volumes and gradients depend on nothing
    # else, and the faces keep their order (the same sums, the same numbers).
    sub_fc = remap[fc]
    keep = (sub_fc[:, 0] >= 0) | (sub_fc[:, 1] >= 0)
    return _correct(y, faces[keep], sub_fc[keep], targets[held], steps=steps, movable=movable, rtol=1e-10,
                    staircase=staircase, weights=weights)


def _mend_slivers(x, faces, face_labels, flip_labels, kinds, lap, ends, comp, targets, movable, *, staircase,
                  steps, weights, relax_iterations):
    """Mend the near-flat triangles the volume correction left; ``(x, faces, mended, flips)``.

    The correction moves each vertex along its component's volume gradient, and where
    neighbouring vertices are pushed unequally (next to a junction curve, where the
    region weights change, or around a re-inflated speck) a triangle can fold nearly
    flat: an obtuse corner pushed onto the opposite edge (BraTS pat0002 at 20
    iterations: one face of aspect ratio 223 made from one of 1.03). For up to
    ``_SLIVER_ROUNDS`` rounds, while faces of aspect ratio above ``_SLIVER_AR`` are
    left: their vertices and one ring around them are relaxed within the surface
    (:func:`_relax_tangentially`, the others held), the edges of those faces are
    Delaunay-flipped within their interface, and the volumes of the components there
    are corrected again by moving only vertices within two rings (as the crossing
    repair does). A round is kept only if every component stays within
    ``_ACCEPT_RESIDUAL`` of its volume, no crossing appears near it, it leaves fewer
    such faces and no worse a face there (:func:`_mend_round`); else it is tried again
    without the relaxation. Where neither is kept for all the faces together, each
    cluster of them (faces sharing a vertex) is tried on its own, the worst first, one
    after another, with the relaxation's full, half, one and no steps, in at most
    ``_MEND_TRIES`` tries in all (seventeenth session: one fold that cannot be mended,
    such as a one-voxel tube collapsed to a thread, no longer holds back the others).
    ``mended`` counts the faces above ``_SLIVER_AR`` that the kept rounds removed (0:
    nothing changed).
    """
    fc, nc = comp["face_component"], comp["n_components"]
    if not nc:
        return x, faces, 0, 0
    relax = int(relax_iterations)
    together = sorted({relax, 0}, reverse=True)
    alone = sorted({relax, relax // 2, min(1, relax), 0}, reverse=True)

    tries = 0  # one-by-one tries made, at most _MEND_TRIES

    def attempt(x, faces, bad, variants, *, count=False):
        nonlocal tries
        for k in variants:
            if count:
                if tries >= _MEND_TRIES:
                    return None
                tries += 1
            got = _mend_round(x, faces, bad, face_labels, flip_labels, kinds, lap, ends, fc, nc, targets,
                              movable, staircase=staircase, steps=steps, weights=weights, relax_iterations=k)
            if got is not None:
                return got
        return None

    mended = flips = 0
    bad = compute_aspect_ratio(x, faces) > _SLIVER_AR
    # Once a round fails on all the faces together, the rest go cluster by cluster; faces of
    # clusters that no variant mended are not tried again (the same faces in the same
    # neighbourhood give the same verdict) and are still counted as left.
    one_by_one = False
    given_up = np.zeros(len(faces), bool)
    for _ in range(_SLIVER_ROUNDS):
        todo = bad & ~given_up
        if not todo.any():
            break
        got = None if one_by_one else attempt(x, faces, todo, together)
        if got is None:
            clusters = _face_clusters(faces, todo)
            variants = alone if one_by_one or len(clusters) > 1 else [k for k in alone if k not in together]
            one_by_one = True
            # The worst first, at most _MEND_TRIES tries in all (each costs a local volume
            # correction, ~30 ms on BraTS: a noisy map can have hundreds of such faces).
            ar = np.zeros(len(faces))
            ar[todo] = compute_aspect_ratio(x, faces[todo])
            worst = [float(ar[c].max()) for c in clusters]
            order = sorted(range(len(clusters)), key=lambda i: (-worst[i], i))
            y, new_faces, done = x, faces, 0
            for i in order:
                if tries >= _MEND_TRIES:
                    break
                one = attempt(y, new_faces, clusters[i], variants, count=True)
                if one is None:
                    given_up |= clusters[i]
                else:
                    y, new_faces, d, _ = one
                    done += d
            if y is x:
                break
            got = y, new_faces, done, None
        y, new_faces, done, still = got
        if still is None:  # cluster by cluster: each try reported only its own neighbourhood
            still = compute_aspect_ratio(y, new_faces) > _SLIVER_AR
        mended += int(bad.sum() - still.sum())
        flips += done
        x, faces, bad = y, new_faces, still
    return x, faces, mended, flips


def _face_clusters(faces, sel):
    """The faces ``sel`` (m,) bool split into groups joined by shared vertices: a list of
    (m,) bool masks, ordered by each group's first face."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    idx = np.flatnonzero(sel)
    if not len(idx):
        return []
    verts, inv = np.unique(faces[idx].ravel(), return_inverse=True)
    k = len(idx)
    rows = np.repeat(np.arange(k), 3)
    graph = coo_matrix((np.ones(3 * k), (rows, k + inv)), shape=(k + len(verts), k + len(verts)))
    _, lab = connected_components(graph, directed=False)
    lab = lab[:k]
    out = []
    for c in lab[np.sort(np.unique(lab, return_index=True)[1])]:
        mask = np.zeros(len(faces), bool)
        mask[idx[lab == c]] = True
        out.append(mask)
    return out


def _mend_round(x, faces, bad, face_labels, flip_labels, kinds, lap, ends, fc, nc, targets, movable, *,
                staircase, steps, weights, relax_iterations):
    """One round of :func:`_mend_slivers` on the faces ``bad``: ``(x, faces, flips, still bad)``,
    or None where it is not kept."""
    n = len(x)
    at = np.zeros(n, bool)
    at[faces[bad].ravel()] = True
    ring = _grow(faces, at, rings=1)
    # Every face of a vertex in the ring: all that relaxing the ring reads, and every face
    # at the ends of a new edge (so a flip cannot make an edge that exists outside).
    sub = np.flatnonzero(_any_corner(ring, faces))
    y = x
    if relax_iterations:
        held_kinds = np.where(ring, kinds, CORNER).astype(kinds.dtype)
        y = _relax_tangentially(x, lap, faces[sub], face_labels[sub], held_kinds, None,
                                iterations=relax_iterations, ends=ends)
    # Flip only the edges of the slivers (a face keeps its labels where two of its
    # vertices are theirs; every other face gets a label of its own, below every label
    # in use: faces next to frozen vertices already carry negative labels of their own).
    labels = flip_labels[sub].copy()
    other = np.flatnonzero(at[faces[sub]].sum(axis=1) < 2)
    below = min(int(labels.min()), 0) if len(labels) else 0
    labels[other] = below - 1 - np.arange(len(other))[:, None]
    new_faces = faces.copy()
    new_faces[sub], done = flip_interface_edges(y, faces[sub], labels, rounds=1)
    local = _grow(new_faces, ring, rings=2)
    near = _any_corner(local, new_faces) | _any_corner(local, faces)
    try:
        y, _ = _correct_near(y, new_faces, fc, nc, targets, movable & local, near, steps=steps,
                             staircase=staircase, weights=weights)
    except MeshError:  # a component there has no movable vertex near
        return None
    if _max_residual(y, new_faces, fc, nc, targets) > _ACCEPT_RESIDUAL:
        return None
    if _crossings_at(y, new_faces, find_self_intersections, changed=near):
        return None
    # Faces with no vertex in `local` neither moved nor changed. Kept only with fewer faces
    # above _SLIVER_AR there (counting any of them, not only those of `bad`: near a
    # cluster mended on its own lie faces of others) and no worse a face than before.
    before = compute_aspect_ratio(x, faces[near])
    after = compute_aspect_ratio(y, new_faces[near])
    if np.count_nonzero(after > _SLIVER_AR) >= np.count_nonzero(before > _SLIVER_AR) or after.max() > before.max():
        return None
    still = bad.copy()
    still[near] = after > _SLIVER_AR
    return y, new_faces, done, still


def _contacts_apart(staircase, faces, shared):
    """The staircase positions, with the vertices that share a position (``shared``: the
    copies of a split corner or edge, where labels touch) moved ``_MID_EDGE_OFFSET`` of
    the way to the mean of their neighbours: each copy goes into its own fan, so the
    copies stay apart in a file whose reader welds vertices by position (STL) and
    touching sheets do not cross."""
    out = staircase.copy()
    if not shared.any():
        return out
    n = len(staircase)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = e[shared[e[:, 0]]]
    total = np.zeros((n, 3))
    np.add.at(total, e[:, 0], staircase[e[:, 1]])
    deg = np.bincount(e[:, 0], minlength=n)
    idx = np.flatnonzero(shared & (deg > 0))
    out[idx] += _MID_EDGE_OFFSET * (total[idx] / deg[idx, None] - staircase[idx])
    return out


def _volumes(x, faces, fc, nc):

    return signed_volumes(x, faces, fc, nc)


def _any_corner(mask, faces):
    """Faces with a vertex in ``mask``, (m,) bool (three gathers: faster than
    ``mask[faces].any(axis=1)``, the same result)."""
    return mask[faces[:, 0]] | mask[faces[:, 1]] | mask[faces[:, 2]]


def _grow(faces, mask, *, rings):
    """``mask`` grown by ``rings`` rings of face neighbours."""
    out = mask.copy()
    for _ in range(int(rings)):
        out[faces[_any_corner(out, faces)].ravel()] = True
    return out


def _around_pairs(faces, pairs, n, *, rings):
    """The vertices of the faces in ``pairs`` (face index pairs), grown by ``rings``
    rings of face neighbours, (n,) bool."""
    hit = np.zeros(n, bool)
    hit[faces[np.asarray(pairs).ravel()].ravel()] = True
    return _grow(faces, hit, rings=rings)


def _crossings_at(y, faces, find, *, changed=None):
    """Crossing face pairs at positions ``y``, sorted rows as a list of tuples.

    ``changed`` (m,) bool, optional: the only faces that moved (or changed) since
    positions already tested; then only pairs with one of them are looked for,
    among the faces whose bounding boxes can reach theirs.
    """
    if changed is None:
        sub = np.arange(len(faces))
    else:
        sub = np.flatnonzero(_faces_near(y, faces, changed))
    after = sub[find(y, faces[sub])] if len(sub) > 1 else np.zeros((0, 2), np.int64)
    if changed is not None and len(after):
        after = after[changed[after].any(axis=1)]
    return [tuple(p) for p in np.sort(after, axis=1).tolist()]


def _faces_near(y, faces, sel, *, backend="auto"):
    """Faces whose bounding box can overlap that of a face in ``sel`` (a superset), (m,) bool.

    Two overlapping boxes have centres within the largest box extent ``c`` on every
    axis, so their centres fall in the same or adjacent cells of a grid of size ``c``.
    """
    if backend != "numpy":
        from meshsmooth.multilabel._kernels import faces_near

        out = faces_near(y, faces, sel)
        if out is not None:
            return out
    tri = y[faces]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    cell = float((hi - lo).max())
    if not cell > 0:
        return np.ones(len(faces), bool)
    k = np.floor(0.5 * (lo + hi) / cell).astype(np.int64)
    k -= k.min(axis=0) - 1
    dims = k.max(axis=0) + 2
    key = (k[:, 0] * dims[1] + k[:, 1]) * dims[2] + k[:, 2]
    off = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(-1, 3)
    ks = k[sel]
    ks = (ks[:, None, :] + off[None, :, :]).reshape(-1, 3)
    want = np.unique((ks[:, 0] * dims[1] + ks[:, 1]) * dims[2] + ks[:, 2])
    return np.isin(key, want)


def _curve_ends(kinds, junction_edges, n):
    """The two junction-edge neighbours of each curve vertex, (n, 2) int (-1: none)."""
    ends = np.full((n, 2), -1, np.int64)
    je = junction_edges
    half = np.concatenate([je, je[:, ::-1]])
    half = half[kinds[half[:, 0]] == CURVE]
    order = np.argsort(half[:, 0], kind="stable")
    half = half[order]
    first = np.r_[True, half[1:, 0] != half[:-1, 0]][: len(half)]
    ends[half[first, 0], 0] = half[first, 1]
    ends[half[~first, 0], 1] = half[~first, 1]
    return ends


def _relax_tangentially(x, lap, faces, face_labels, kinds, junction_edges, *, iterations=5,
                        step=0.5, ends=None, backend="auto"):
    """Move vertices within their surface (or along their curve) to even out triangles.

    Each interface vertex moves toward the area-weighted mean of the centroids of
    its faces, projected on its tangent plane: the area-weighted centroid evens out
    triangle areas and angles where the vertex's valence is irregular (next to
    junction curves), where the umbrella's neighbour average leaves thin wedges
    (BraTS pat0002's enhancing label: mean aspect ratio 1.151 against 1.192 with the
    umbrella; fifteenth session, see the module notes). Normals of interface
    vertices come from faces oriented out of their smaller label, so both windings of
    one interface agree. Curve vertices move along the chord of their two curve
    neighbours (``ends``, from :func:`_curve_ends`) by the umbrella ``lap``'s
    displacement; corners stay.
    """
    from meshsmooth.multilabel._kernels import normals_and_centroids, relax_steps

    f = faces.copy()
    flip = face_labels[:, 0] > face_labels[:, 1]
    f[flip] = f[flip][:, ::-1]
    n = len(x)
    if ends is None:
        ends = _curve_ends(kinds, junction_edges, n)
    lap = lap.tocsr()
    if backend != "numpy":
        out = relax_steps(x, lap.indptr, lap.indices, lap.data, f, kinds, ends, int(iterations), float(step))
        if out is not None:
            return out
    curve = np.flatnonzero((kinds == CURVE) & (ends[:, 1] >= 0))
    iface = kinds == INTERFACE
    x = x.copy()
    for _ in range(int(iterations)):
        vn, cs, ws = normals_and_centroids(x, f, backend="numpy")
        vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
        dt = np.zeros_like(x)
        ok = iface & (ws > 0)
        di = cs[ok] / ws[ok, None] - x[ok]
        dt[ok] = di - np.einsum("ij,ij->i", di, vn[ok])[:, None] * vn[ok]
        d = lap[curve] @ x
        t = x[ends[curve, 1]] - x[ends[curve, 0]]
        t /= np.maximum(np.linalg.norm(t, axis=1), 1e-300)[:, None]
        dt[curve] = np.einsum("ij,ij->i", d, t)[:, None] * t
        x += step * dt
    return x


def _slide_split_curves(x, faces, face_labels, kinds, adjacency, sheets, regions, topo, voxel, *,
                        anchor, to_voxels, frozen=None):
    """Give the components back the volume they lost along the curves a region splits,
    by sliding those curves within the region's surface (eighteenth session).

    Where the labels inside a region meet its surface (a one-voxel plate of the
    non-enhancing label on the enhancing rim, under the tumour core's surface), the
    region's surface rounds the voxel step over the curve, and the curve stays at the
    step's middle: the plate loses the corner the rounding cut and its neighbour
    inside gains it. Correcting that along the sheets' normals dents the neighbour's
    surface next to every such curve. Moving the curve across the region's surface
    (in its tangent plane there) trades the same volume between the two labels
    inside without changing the region's shape, and leaves the sheet between them
    meeting the region's surface at a flatter angle.

    Damped Newton steps (``_SLIDE_STEPS``, Levenberg-Marquardt ``_SLIDE_DAMPING``) on
    every component's volume with only these curve vertices moving, each by at most
    ``_SLIDE_CAP`` voxels and ``_SLIDE_EDGE_SHARE`` of its edges to neighbours that do
    not follow, and within the half-voxel box around its voxel corner; the interface
    vertices up to three rings away follow by ``_SLIDE_RINGS`` of their moved
    neighbours' mean displacement, in their own tangent plane. Where that folds a
    triangle past ``_SLIVER_AR``, the slides around it are undone.
    The exact volume correction after the smoothing is still what makes every volume
    exact. ``anchor``: the positions the smoothing started from; ``to_voxels``: world
    displacements to voxel units. Returns a new array (``x`` itself where no curve
    slides).
    """
    from scipy.sparse import csr_matrix, diags
    from scipy.sparse.linalg import splu

    from meshsmooth.multilabel._kernels import component_volumes, normals_and_centroids

    n = len(x)
    internal, region_of = sheets["internal_pair"], sheets["split_region"]
    curves = (internal >= 0) & topo["movable"]
    slide = curves if frozen is None else curves & ~frozen
    if not slide.any():
        return x
    # The region's outward normal at each sliding vertex: its faces on the region's two
    # sheets (not the one inside), each wound out of the region. Only the faces at a
    # sliding vertex change while they slide.
    touch = np.flatnonzero(_any_corner(slide, faces))
    sub, sub_labels = faces[touch], face_labels[touch]
    pid = sheets["face_pair"][touch]  # flips keep each face's labels
    member = np.zeros((len(regions), max(int(face_labels.max()), max(max(r) for r in regions)) + 1), bool)
    for r, region in enumerate(regions):
        member[r, list(region)] = True
    fv = sub.ravel()
    fi = np.repeat(np.arange(len(sub)), 3)
    sel = slide[fv] & (pid[fi] != internal[fv])
    v, f = fv[sel], fi[sel]
    fn = np.cross(x[sub[:, 1]] - x[sub[:, 0]], x[sub[:, 2]] - x[sub[:, 0]])
    out_of = np.where(member[region_of[v], sub_labels[f, 0]], 1.0, -1.0)
    nu = np.zeros((n, 3))
    np.add.at(nu, v, fn[f] * out_of[:, None])
    length = np.linalg.norm(nu, axis=1)
    slide &= length > 0
    idx = np.flatnonzero(slide)
    if len(idx) == 0:
        return x
    nu = nu[idx] / length[idx, None]
    comp, targets = topo["components"], topo["targets"]
    fc, nc = comp["face_component"][touch], comp["n_components"]
    system = _VolumeSystem(sub, fc, n, nc, slide)
    scale = np.maximum(np.abs(targets), 1e-12)
    at = np.searchsorted(idx, system.slot_v)  # each slot's row among the sliding vertices
    nv = nu[at]
    start, y = x.copy(), x.copy()
    # The volumes change only through the faces at a sliding vertex. Those are no closed
    # surface, so their share is taken about points that stay put.
    fixed = x[_component_points(sub, fc, nc)]
    res0 = _volumes(x, faces, comp["face_component"], nc) - targets - component_volumes(x, sub, fc, nc,
                                                                                        origins=fixed)
    # Each within _SLIDE_CAP voxels and a share of its edges (those to interface neighbours,
    # which follow by _SLIDE_RINGS[0] of its slide, count 1 / (1 - that) as long), so no
    # triangle folds.
    indptr, indices = adjacency
    follow = (kinds == INTERFACE) & topo["movable"]
    if frozen is not None:
        follow &= ~frozen
    deg = np.diff(indptr)[idx]
    owner = np.repeat(idx, deg)
    nbr = indices[np.repeat(indptr[idx] - np.cumsum(deg) + deg, deg) + np.arange(deg.sum())]
    keep = np.where(follow[nbr], 1.0 - _SLIDE_RINGS[0], 1.0)
    edge = np.linalg.norm(x[nbr] - x[owner], axis=1) / keep
    short = np.full(n, np.inf)
    np.minimum.at(short, owner, edge)
    cap = np.minimum(_SLIDE_CAP * voxel, _SLIDE_EDGE_SHARE * short[idx])
    # And none leaves the half-voxel box around its voxel corner (the hold's box, Gibson's
    # cell): the curve stays as close to the voxel boundary as the Taubin steps keep it.
    u0 = (x[idx] - anchor[idx]) @ to_voxels.T
    for _ in range(_SLIDE_STEPS):
        res = res0 + component_volumes(y, sub, fc, nc, origins=fixed)
        g = system.gradients(y) / scale[system.slot_c][:, None]
        # Damped by the gradients before the projection: a component whose volume the
        # slides barely change (its gradient across the region's surface, as the edema's
        # is) keeps a small multiplier instead of a large one along what is left.
        full = np.bincount(system.slot_c, weights=np.einsum("ij,ij->i", g, g), minlength=nc)
        g -= np.einsum("ij,ij->i", g, nv)[:, None] * nv
        jjt = system.normal_matrix(g)
        # A component without a sliding vertex gets a unit row (and no move).
        jjt = jjt + diags(_SLIDE_DAMPING * full + np.where(full > 0, 0.0, 1.0), format="csc")
        lam = splu(jjt).solve(res / scale)
        t = y[idx] - system.transpose_apply(g, lam)[idx] - start[idx]
        w = t @ to_voxels.T
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(w > 0, (_SLIDE_BOX - u0) / w, np.where(w < 0, (-_SLIDE_BOX - u0) / w, np.inf))
        frac = np.clip(np.minimum(room.min(axis=1), cap / np.maximum(np.linalg.norm(t, axis=1), 1e-300)), 0.0, 1.0)
        y[idx] = start[idx] + t * frac[:, None]
    disp = y - start
    moved = slide.copy()
    disp[~moved] = 0.0
    adj = csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))
    vn = normals_and_centroids(start, faces)[0]  # faces wound out of their smaller label
    vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
    for share in _SLIDE_RINGS:
        count = adj @ moved.astype(np.float64)
        ring = follow & ~moved & (count > 0)
        if not ring.any():
            break
        dr = (adj @ disp)[ring] / count[ring, None] * share
        dr -= np.einsum("ij,ij->i", dr, vn[ring])[:, None] * vn[ring]
        disp[ring] = dr
        moved |= ring
    # Where the slides fold a triangle nearly flat, the vertices around it stay where they
    # were: no Taubin step follows to even it out. (Crossings are the correction's repair's:
    # on BraTS the slides made at most one pair, and a search for them took ~50 ms.)
    near = np.flatnonzero(_any_corner(moved, faces))
    ar0 = compute_aspect_ratio(start, faces[near])
    for _ in range(_SLIDE_UNDO_TRIES):
        ar1 = compute_aspect_ratio(start + disp, faces[near])
        folded = near[(ar1 > _SLIVER_AR) & (ar1 > ar0)]
        if not len(folded):
            return start + disp
        undone = np.zeros(n, bool)
        undone[faces[folded].ravel()] = True
        disp[_grow(faces, undone, rings=1)] = 0.0
    return start


def _away_from_contacts(surface, face_component, n_components, copies):
    """Vertices the volume correction may move: all but the split copies
    (``copies``, from :func:`_contact_copies`).

    Where a label touches itself (or another part of the surface) only along an
    edge or at a corner, the extraction made several vertices at one position;
    inflating both sides there along their normals pushes them into each other,
    so those vertices keep their smoothed position. A component left with no
    movable vertex (a speck touching others only through such contacts) gets
    its vertices back.
    """
    movable = ~copies
    faces = surface.faces
    has = np.zeros(n_components, bool)
    for side in (0, 1):
        c = face_component[:, side]
        ok = c >= 0
        np.logical_or.at(has, c[ok], movable[faces[ok]].any(axis=1))
    lost = np.flatnonzero(~has)
    if len(lost):
        for side in (0, 1):
            c = face_component[:, side]
            sel = np.isin(c, lost)
            movable[faces[sel].ravel()] = True
    return movable


def _contact_copies(surface):
    """Vertices that share their staircase position with another (the copies of a split
    corner or edge, where labels touch), (n,) bool."""
    aff = surface.meta.get("affine")
    if aff is None:
        _, inv, cnt = np.unique(surface.staircase_vertices, axis=0, return_inverse=True,
                                return_counts=True)
    else:
        # Staircase vertices sit on a quarter-voxel lattice (corners, mid-edges, face
        # centres): an integer key per position is exact and faster than row-unique.
        a_inv = np.linalg.inv(aff)
        q = np.round(4.0 * (surface.staircase_vertices @ a_inv[:3, :3].T + a_inv[:3, 3])).astype(np.int64)
        q -= q.min(axis=0)
        base = int(q.max()) + 1
        _, inv, cnt = np.unique((q[:, 0] * base + q[:, 1]) * base + q[:, 2], return_inverse=True,
                                return_counts=True)
    return cnt[inv.ravel()] > 1
