// sqrt_fx: twin of firmware_model.fixed.lut.sqrt_fx, the square root of a fixed-point value:
//   N = x 2^d, d = 2 out.frac - x.frac >= 0 (exact);  r = isqrt(N), rem = N - r^2
//   r += (rem > r) for the nearest modes (no ties: sqrt(N) = r + 1/2 has no integer N)
//   y = requant(r, 0, out) (fx_resize: the out format's overflow mode)
// x < 0 (a signed x format) is the model's FLAG_BAD_INPUT: `bad`, and it counts as 0.
// The root is found digit by digit (restoring, one result bit per cycle, two bits of N each):
//   rem = 4 rem + next two bits of N;  if rem >= 4 r + 1: rem -= 4 r + 1, r = 2 r + 1  else r = 2 r
// start (1 cycle, idle only) -> done pulses CYCLES = NB/2 + 1 cycles later (NB = x.mag + d rounded
// up to even, >= 4) with y, ovf (FLAG_SAT / OVERFLOW / WRAP of the output) and bad, held until the
// next start. Needs x.mag + d <= 62, as the model (lut.sqrt_raw refuses other formats).
`default_nettype none
module sqrt_fx #(
    parameter integer X_SIGNED = 0,
    parameter integer X_INT = 2,
    parameter integer X_FRAC = 20,
    parameter integer OUT_SIGNED = 0,
    parameter integer OUT_INT = 1,
    parameter integer OUT_FRAC = 20,
    parameter integer RND = 0,
    parameter integer OVF = 0
) (
    input  wire                                         clk,
    input  wire                                         rst,
    input  wire                                         start,
    input  wire [X_SIGNED + X_INT + X_FRAC - 1:0]       x,
    output reg                                          done,
    output wire                                         busy,
    output reg  [OUT_SIGNED + OUT_INT + OUT_FRAC - 1:0] y,
    output reg                                          ovf,
    output reg                                          bad
);
    localparam integer XW = X_SIGNED + X_INT + X_FRAC;
    localparam integer XM = X_INT + X_FRAC;              // magnitude bits of x >= 0
    localparam integer OW = OUT_SIGNED + OUT_INT + OUT_FRAC;
    localparam integer D = 2 * OUT_FRAC - X_FRAC;
    localparam integer NB = ((XM + D) % 2 == 0) ? XM + D : XM + D + 1;
    localparam integer QW = NB / 2;                       // bits of isqrt(N)
    localparam integer RW = QW + 2;                       // rem <= 2 r < 2^(QW + 1), and 4 r + 1
    localparam integer CW = (QW + 1 > 1) ? $clog2(QW + 1) : 1;
    // the rounding codes of firmware_model.fixed.ops: RND_FLOOR = 2 and RND_ZERO = 4 truncate
    // (r >= 0: the same), every other mode is nearest
    localparam integer NEAREST = (RND != 2 && RND != 4) ? 1 : 0;

    reg [NB-1:0] n_r;         // the bits of N still to bring down, highest first
    reg [QW-1:0] q;
    reg [RW-1:0] rem;
    reg [CW-1:0] cnt;
    reg running, fin_r;
    assign busy = running | fin_r;

    wire neg = (X_SIGNED != 0) && x[XW-1];
    wire [XM-1:0] xmag = x[XM-1:0];
    wire [RW+1:0] rem4 = {rem, n_r[NB-1:NB-2]};
    wire [RW+1:0] trial = {{2{1'b0}}, q, 2'b01};
    wire take = rem4 >= trial;
    wire [RW+1:0] rem_next = take ? rem4 - trial : rem4;

    // r + (rem > r) in QW + 1 bits, unsigned, OUT_FRAC fraction bits: fx_resize applies out's overflow
    wire [QW:0] r_rnd = {1'b0, q} + {{QW{1'b0}}, (NEAREST != 0) && (rem > {{(RW - QW){1'b0}}, q})};
    wire [OW-1:0] rq_y;
    wire rq_ovf;
    fx_resize #(
        .IN_SIGNED(0), .IN_INT(QW + 1 - OUT_FRAC), .IN_FRAC(OUT_FRAC),
        .OUT_SIGNED(OUT_SIGNED), .OUT_INT(OUT_INT), .OUT_FRAC(OUT_FRAC), .RND(RND), .OVF(OVF)
    ) u_rq (.x(r_rnd), .y(rq_y), .ovf(rq_ovf));

    always @(posedge clk) begin
        done <= 1'b0;
        if (rst) begin
            running <= 1'b0;
            fin_r <= 1'b0;
            y <= {OW{1'b0}};
            ovf <= 1'b0;
            bad <= 1'b0;
        end else if (start && !busy) begin
            // N = x 2^d, left-aligned in NB bits; a negative x counts as 0
            n_r <= neg ? {NB{1'b0}} : ({{(NB - XM){1'b0}}, xmag} << D);
            bad <= neg;
            q <= {QW{1'b0}};
            rem <= {RW{1'b0}};
            cnt <= QW[CW-1:0];
            running <= 1'b1;
        end else if (running) begin
            rem <= rem_next[RW-1:0];
            q <= {q[QW-2:0], take};
            n_r <= {n_r[NB-3:0], 2'b00};
            cnt <= cnt - 1'b1;
            if (cnt == {{(CW - 1){1'b0}}, 1'b1}) begin
                running <= 1'b0;
                fin_r <= 1'b1;
            end
        end else if (fin_r) begin
            y <= rq_y;
            ovf <= rq_ovf;
            done <= 1'b1;
            fin_r <= 1'b0;
        end
    end
endmodule
`default_nettype wire
