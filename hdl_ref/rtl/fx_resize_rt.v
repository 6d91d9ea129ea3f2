// fx_resize_rt: fx_resize (RND half up = 0, OVF checked = 1: clamp and flag) of a signed IN_W-bit
// raw with the format a run-time input, two registered stages (force_top: every product of the
// shared multiplier through one of these instead of one fx_resize per product kind).
// The input has some frac F, the output frac G and M = int + frac magnitude bits (signed or not):
// the raw result is round(x 2^-(F - G)) saturated to the output range. The caller gives
//   r  = F - G + LS (0 .. 2^RB - 1): x 2^LS is shifted right by r (LS = the largest left shift);
//   mk = the mask of bits M_LO .. M_HI - 1 that lie at or above M (bits below M_LO: 0, from M_HI: 1),
//   sg = the output is signed,
// with x (all in the same cycle). Stage 1: q = floor(x 2^LS / 2^r) and the half bit below it.
// Stage 2: v = q + half (exact: when half is set, r >= 1 and |q| < 2^(IN_W + LS - 2)); above = v >=
// 2^M, under = v < -2^M (signed) / v < 0 (unsigned), as fx_resize "quantise, then overflow";
// y = the bound or v's low Y_W bits: each caller takes its format's width (M + sg bits), ovf = the
// clamp fired. Result 2 cycles after x.
`default_nettype none
module fx_resize_rt #(
    parameter integer IN_W = 43,
    parameter integer LS = 6,
    parameter integer RB = 5,
    parameter integer M_LO = 17,
    parameter integer M_HI = 45,
    parameter integer Y_W = 46
) (
    input  wire                   clk,
    input  wire [IN_W-1:0]        x,
    input  wire [RB-1:0]          r,
    input  wire [M_HI-M_LO-1:0]   mk,
    input  wire                   sg,
    output reg  [Y_W-1:0]         y,
    output reg                    ovf
);
    localparam integer QW = IN_W + LS;            // q (signed): x 2^LS, or less after a right shift
    wire signed [QW:0] t = $signed({x, {(LS + 1){1'b0}}}) >>> r;
    reg signed [QW-1:0] q;
    reg h, sg_q;
    reg [M_HI-M_LO-1:0] mk_q;
    always @(posedge clk) begin
        q <= t[QW:1];
        h <= t[0];
        mk_q <= mk;
        sg_q <= sg;
    end
    wire [QW-2:0] hm = {{(QW - 1 - M_HI){1'b1}}, mk_q, {M_LO{1'b0}}};  // bits >= M
    wire signed [QW-1:0] v = q + $signed({{(QW - 1){1'b0}}, h});
    wire above = ~v[QW-1] & |(v[QW-2:0] & hm);
    wire under = v[QW-1] & (~sg_q | ~&(v[QW-2:0] | ~hm));
    always @(posedge clk) begin
        y <= above ? ~hm[Y_W-1:0] : (under ? (hm[Y_W-1:0] & {Y_W{sg_q}}) : v[Y_W-1:0]);
        ovf <= above | under;
    end
endmodule
`default_nettype wire
