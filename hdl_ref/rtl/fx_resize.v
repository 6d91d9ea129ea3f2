// fx_resize: twin of firmware_model.fixed.ops.fx_resize. A raw value of format IN is re-expressed
// in format OUT: the exact value is rounded onto the output grid (RND), then the overflow mode
// (OVF) is applied -- the same "quantise, then overflow" order as ops.py, so a rounding carry can
// saturate. The input is widened until every intermediate is exact, whatever the formats (the
// numba model is exact for every frac difference, including d >= 64), hence no special cases.
// Formats follow docs/fixed_point.md: width = SIGNED + INT + FRAC; INT or FRAC may be negative.
// Combinational; the ovf output is the op's FLAG_SAT / FLAG_OVERFLOW / FLAG_WRAP.
`default_nettype none
module fx_resize #(
    parameter integer IN_SIGNED = 1,
    parameter integer IN_INT = 1,
    parameter integer IN_FRAC = 14,
    parameter integer OUT_SIGNED = 1,
    parameter integer OUT_INT = 1,
    parameter integer OUT_FRAC = 14,
    parameter integer RND = 0,  // ops.RND_*: 0 half up, 1 half even, 2 floor, 3 half away, 4 zero
    parameter integer OVF = 0   // ops.OVF_*: 0 sat, 1 checked (clamps like sat), 2 wrap
) (
    input  wire [IN_SIGNED + IN_INT + IN_FRAC - 1:0]    x,
    output wire [OUT_SIGNED + OUT_INT + OUT_FRAC - 1:0] y,
    output wire                                         ovf
);
    localparam integer IN_W = IN_SIGNED + IN_INT + IN_FRAC;
    localparam integer OUT_W = OUT_SIGNED + OUT_INT + OUT_FRAC;
    localparam integer OUT_MAG = OUT_INT + OUT_FRAC;
    localparam integer D = IN_FRAC - OUT_FRAC;
    localparam integer RS = (D > 0) ? D : 0;    // right shift (rounded)
    localparam integer LS = (D < 0) ? -D : 0;   // left shift (exact, may overflow)
    // signed, one spare bit for an unsigned input, and room for the sign above the shifted-out
    // bits so that floor() of a tiny negative value is -1
    localparam integer BASE = (IN_W + 1 > RS + 2) ? IN_W + 1 : RS + 2;
    localparam integer XW = BASE + LS;

    wire signed [XW-1:0] xe;
    generate
        if (IN_SIGNED != 0) begin : g_sext
            assign xe = {{(XW - IN_W){x[IN_W-1]}}, x};
        end else begin : g_zext
            assign xe = {{(XW - IN_W){1'b0}}, x};
        end
    endgenerate

    wire signed [XW-1:0] xs = xe <<< LS;
    wire signed [XW-1:0] q = xs >>> RS;         // floor(x 2^-d)
    /* verilator lint_off UNUSEDSIGNAL */
    wire neg = xs[XW-1];                        // unused by some rounding modes
    /* verilator lint_on UNUSEDSIGNAL */
    wire inc;
    generate
        if (RS == 0) begin : g_exact
            assign inc = 1'b0;
        end else begin : g_round
            wire half = xs[RS-1];               // remainder >= 1/2 LSB
            /* verilator lint_off UNUSEDSIGNAL */
            wire below;                         // remainder bits under the half bit
            /* verilator lint_on UNUSEDSIGNAL */
            if (RS == 1) begin : g_b1
                assign below = 1'b0;
            end else begin : g_bn
                assign below = |xs[RS-2:0];
            end
            if (RND == 0) begin : g_half_up
                assign inc = half;
            end else if (RND == 1) begin : g_half_even
                assign inc = half & (below | q[0]);
            end else if (RND == 2) begin : g_floor
                assign inc = 1'b0;
            end else if (RND == 3) begin : g_half_away
                // on a tie the value is q + 1/2, positive iff the input is
                assign inc = half & (below | ~neg);
            end else begin : g_zero
                assign inc = neg & (half | below);
            end
        end
    endgenerate

    // Overflow without comparators: with M = OUT_MAG, q = H 2^M + Lq (Lq the low M bits) and c the
    // carry of Lq + inc, the value is v = (H + c) 2^M + low, low < 2^M. So v > 2^M - 1 iff H + c >= 1,
    // v < -2^M iff H + c <= -2 (signed out), v < 0 iff H + c <= -1 (unsigned out): reductions over
    // H's bits and c, no carry chain wider than the output. (A widening resize, where H is copies of
    // the sign bit, reduces to wiring.) y is the low OUT_W bits of v: low, and (H + c)[0] = H[0] ^ c
    // for a signed output.
    localparam integer M = OUT_MAG;
    localparam integer XE = (XW > M + 2) ? XW : M + 2;
    localparam integer HW = XE - M;             // >= 2
    wire signed [XE-1:0] qe = {{(XE - XW){q[XW-1]}}, q};
    wire [HW-1:0] h = qe[XE-1:M];
    wire hs = h[HW-1];
    wire c;
    wire [OUT_W-1:0] vlow;                      // v mod 2^OUT_W
    generate
        if (M == 0) begin : g_m0
            assign c = inc;
            if (OUT_SIGNED != 0) begin : g_s
                assign vlow = h[0] ^ c;
            end
        end else begin : g_m
            wire [M:0] ls;
            if (RS == 0) begin : g_nr            // no rounding: no adder
                assign ls = {1'b0, qe[M-1:0]};
            end else begin : g_r
                assign ls = {1'b0, qe[M-1:0]} + {{M{1'b0}}, inc};
            end
            assign c = ls[M];
            if (OUT_SIGNED != 0) begin : g_s
                assign vlow = {h[0] ^ c, ls[M-1:0]};
            end else begin : g_u
                assign vlow = ls[M-1:0];
            end
        end
    endgenerate
    wire h_zero = ~|h;
    wire h_ones = &h;
    wire h_ge1 = ~hs & ~h_zero;                 // H >= 1
    wire above = h_ge1 | (h_zero & c);
    wire under;
    generate
        if (OUT_SIGNED != 0) begin : g_lo_s
            // H <= -2, except H = -2 with a carry (H + c = -1)
            assign under = hs & ~h_ones & ~(c & (&h[HW-1:1]) & ~h[0]);
        end else begin : g_lo_u
            assign under = hs & ~(h_ones & c);  // H <= -1, except H = -1 with a carry
        end
    endgenerate
    assign ovf = above | under;
    generate
        if (OVF == 2) begin : g_wrap
            assign y = vlow;
        end else begin : g_sat
            wire [OUT_W-1:0] hi = {{OUT_SIGNED{1'b0}}, {M{1'b1}}};
            wire [OUT_W-1:0] lo = ~hi & {OUT_W{OUT_SIGNED != 0}};
            assign y = above ? hi : (under ? lo : vlow);
        end
    endgenerate
endmodule
`default_nettype wire
