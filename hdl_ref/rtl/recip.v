// recip: twin of firmware_model.fixed.lut.recip, 1/x without a divider:
//   a = |x|, L = bit_length(a), m = top 31 bits of a normalised (m/2^31 in [1/2, 1))
//   y = seed[m[29:30-S]]                               (seed table from lut.build_recip)
//   ITER times: e = (2^62 - m y + 2^30) >> 31 ;  y = (y e + 2^29) >> 30
//   y = -y if x < 0 ; result = requant(y, d = 30 + L - x.frac - out.frac)
// The variable shift d is turned into a constant one: y is shifted left by (A_W - L) >= 0, which
// is exact, and the constant-shift fx_resize then does the model's single rounding/overflow.
// One multiplier is shared by the 2 products of each Newton step (sequential FSM):
// start (1 cycle, idle only) -> done pulses CYCLES = 3 + 4 ITER + OUT_REG + PIPE (1 + 2 ITER + X_SIGNED) cycles
// later with y valid (held until the next start). x == 0 gives the output maximum and div_zero, as
// the model does.
// PIPE = 1 (force_top): every path of the FSM cut at the device's register-to-register depth: |x|
// and its bit length registered with x at start (not computed from x_r before the normalising
// shift; a signed x's bit length one state later, S_LEN), the seed table read into its own register (the
// block RAM's output register: the normalisation no longer feeds the RAM address) and loaded one
// state later (S_LOAD), the 34 x 34 Newton product from operand registers (no state-decoded
// multiplexer before the DSPs; the operands are written where y and e are) into four registered
// 17/18-bit partial products (S_MUL*), summed in the next state (S_ACC*). Same results bit for bit.
`default_nettype none
module recip #(
    parameter integer X_SIGNED = 1,
    parameter integer X_INT = 3,
    parameter integer X_FRAC = 12,
    parameter integer OUT_SIGNED = 1,
    parameter integer OUT_INT = 13,
    parameter integer OUT_FRAC = 16,
    parameter integer SEED_BITS = 7,
    parameter integer ITER = 2,
    parameter integer RND = 0,
    parameter integer OVF = 0,
    parameter integer OUT_REG = 0,    // 1: the shifted y registered before the requantisation (+1 cycle)
    parameter integer PIPE = 0,       // 1: the pipelined FSM above (+1 + 2 ITER + X_SIGNED cycles)
    parameter integer NARROW = 0,     // 1: the requantisation's overflow from bit lengths (below)
    parameter SEED_FILE = "recip_seed.hex"
) (
    input  wire                                         clk,
    input  wire                                         rst,
    input  wire                                         start,
    input  wire [X_SIGNED + X_INT + X_FRAC - 1:0]       x,
    output reg                                          done,
    output wire                                         busy,
    output reg  [OUT_SIGNED + OUT_INT + OUT_FRAC - 1:0] y,
    output reg                                          ovf,
    output reg                                          div_zero
);
    localparam integer XW = X_SIGNED + X_INT + X_FRAC;
    localparam integer OW = OUT_SIGNED + OUT_INT + OUT_FRAC;
    localparam integer AW = X_INT + X_FRAC + 1;        // |x| of a signed x can be 2^mag
    localparam integer NW = (AW > 31) ? AW : 31;
    localparam integer LW = 8;
    localparam [LW-1:0] NW_L = NW[LW-1:0];
    localparam integer ITER_LAST32 = (ITER > 0) ? ITER - 1 : 0;
    localparam [3:0] ITER_LAST = ITER_LAST32[3:0];
    localparam [LW-1:0] AW_L = AW[LW-1:0];
    localparam integer S = SEED_BITS;
    localparam integer YW = 34;                        // y <= 2^31 + 1, signed, with headroom
    localparam integer PW = 2 * YW;
    localparam integer ZW = YW + AW;                   // y << (AW - L), exact
    // z holds the value y 2^-(30 + AW - x.frac): a fixed frac, the shift above made it constant
    localparam integer Z_FRAC = 30 + AW - X_FRAC;

    localparam [3:0] S_IDLE = 4'd0, S_NORM = 4'd1, S_SEED = 4'd2, S_MUL1 = 4'd3, S_E = 4'd4,
                     S_MUL2 = 4'd5, S_Y = 4'd6, S_OUT = 4'd7, S_Z = 4'd8, S_LOAD = 4'd9, S_LEN = 4'd12,
                     S_ACC1 = 4'd10, S_ACC2 = 4'd11;
    // the state after the last Newton step (or the seed): the output, or first the z register
    localparam [3:0] S_END = (OUT_REG != 0) ? S_Z : S_OUT;
    reg [3:0] state;
    assign busy = state != S_IDLE;

    reg [XW-1:0] x_r;
    wire neg_x = (X_SIGNED != 0) && x_r[XW-1];
    wire signed [AW:0] xe;
    generate
        if (X_SIGNED != 0) begin : g_sx
            assign xe = {x_r[XW-1], x_r};
        end else begin : g_ux
            assign xe = {2'b00, x_r};
        end
    endgenerate
    /* verilator lint_off UNUSEDSIGNAL */
    wire signed [AW:0] nxe = -xe;                      // -(-2^mag) = 2^mag fits AW bits
    wire [AW-1:0] a_x = neg_x ? nxe[AW-1:0] : xe[AW-1:0];
    /* verilator lint_on UNUSEDSIGNAL */
    // PIPE: |x| of the input, registered with x at start (force_top's dvms_f -> inv_ms recip had
    // x_r -> |x| -> bit length -> shift -> seed address as its critical path, 17.0 ns)
    wire signed [AW:0] xi_e;
    generate
        if (X_SIGNED != 0) begin : g_sxi
            assign xi_e = {x[XW-1], x};
        end else begin : g_uxi
            assign xi_e = {2'b00, x};
        end
    endgenerate
    /* verilator lint_off UNUSEDSIGNAL */
    wire signed [AW:0] xi_n = -xi_e;
    /* verilator lint_on UNUSEDSIGNAL */
    wire [AW-1:0] a_in = ((X_SIGNED != 0) && x[XW-1]) ? xi_n[AW-1:0] : xi_e[AW-1:0];
    reg [AW-1:0] a_r;
    wire [AW-1:0] a = (PIPE != 0) ? a_r : a_x;

    // bit_length and normalisation (m = a << (31 - L) or a >> (L - 31), as the model); PIPE: the
    // bit length of the input's |x|, registered at start with it (len_r), the shift one state later
    // a signed x: |x| first, its bit length a state later (S_LEN: the 44-bit negation and the bit
    // length in one cycle were a 13-15 ns path of force_top's dvms_f recip)
    localparam integer LEN_REG = (PIPE != 0 && X_SIGNED != 0) ? 1 : 0;
    wire [AW-1:0] a_len = (PIPE != 0 && LEN_REG == 0) ? a_in : a;
    reg [LW-1:0] len;
    integer k;
    always @* begin
        len = {LW{1'b0}};
        for (k = 0; k < AW; k = k + 1)
            if (a_len[k]) len = k[LW-1:0] + 1'b1;
    end
    reg [30:0] m_r;
    reg [LW-1:0] len_r;
    wire [LW-1:0] len_n = (PIPE != 0) ? len_r : len;
    wire [NW-1:0] aw = {{(NW - AW){1'b0}}, a};
    wire [NW-1:0] na = aw << (NW_L - len_n);
    wire [30:0] m = na[NW-1:NW-31];

    reg neg_r, zero_r;
    reg [31:0] seed [0:(1 << S) - 1];
    initial $readmemh(SEED_FILE, seed);

    reg signed [YW-1:0] y_r, e_r;
    reg signed [YW-1:0] mul_a, mul_b;
    reg signed [PW-1:0] p_r;
    // PIPE: the seed word registered (block RAM output register), the product's operand registers,
    // its four partial products (a = ah 2^17 + al, al unsigned 17 bits: each fits a MULT18X18D) and
    // their exact sum
    reg [31:0] seed_q;
    always @(posedge clk) seed_q <= (PIPE != 0) ? seed[m_r[29:30-S]] : 32'd0;
    reg signed [YW-1:0] op_a, op_b;
    wire signed [17:0] op_al = $signed({1'b0, op_a[16:0]}), op_bl = $signed({1'b0, op_b[16:0]});
    wire signed [16:0] op_ah = op_a[33:17], op_bh = op_b[33:17];
    reg signed [35:0] pp_lh, pp_hl;
    reg signed [33:0] pp_hh;
    reg [33:0] pp_ll;                                  // al bl < 2^34: its low 34 bits
    // ah bh 2^34 + al bl is a concatenation (0 <= al bl < 2^34): two carry chains, not three
    /* verilator lint_off UNUSEDSIGNAL */
    wire signed [36:0] pp_mid = $signed({pp_lh[35], pp_lh}) + $signed({pp_hl[35], pp_hl});
    /* verilator lint_on UNUSEDSIGNAL */
    wire signed [PW-1:0] pp_sum = $signed({pp_hh, pp_ll})
                                + ($signed({{(PW - 37){pp_mid[36]}}, pp_mid}) <<< 17);
    reg [3:0] it;
    /* verilator lint_off UNUSEDSIGNAL */
    // e and y are < 2^32 by the model's proof (docs/fixed_point.md 5.2): high bits unused
    wire signed [PW-1:0] two62 = {{(PW - 63){1'b0}}, 1'b1, 62'd0};
    wire signed [PW-1:0] e_full = (two62 - p_r + (1 << 30)) >>> 31;
    wire signed [PW-1:0] y_full = (p_r + (1 << 29)) >>> 30;
    /* verilator lint_on UNUSEDSIGNAL */
    wire signed [YW-1:0] e_nx = e_full[YW-1:0];
    wire signed [YW-1:0] y_nx = y_full[YW-1:0];

    always @* begin
        if (state == S_MUL1) begin
            mul_a = $signed({{(YW - 31){1'b0}}, m_r});
            mul_b = y_r;
        end else begin
            mul_a = y_r;
            mul_b = e_r;
        end
    end

    always @(posedge clk) begin  // PIPE = 0: no partial products (one product, p_r)
        pp_ll <= (PIPE != 0) ? op_al * op_bl : 34'sd0;
        pp_lh <= (PIPE != 0) ? op_al * op_bh : 36'sd0;
        pp_hl <= (PIPE != 0) ? op_ah * op_bl : 36'sd0;
        pp_hh <= (PIPE != 0) ? op_ah * op_bh : 34'sd0;
    end

    wire signed [YW-1:0] y_sgn = neg_r ? -y_r : y_r;
    wire signed [ZW-1:0] z = $signed({{AW{y_sgn[YW-1]}}, y_sgn}) <<< (AW_L - len_r);
    // OUT_REG: force_top's dvms_f -> inv_ms recip had y_r -> negate -> 77-bit shift -> round -> y as
    // its critical path (18.1 ns)
    reg signed [ZW-1:0] z_r;
    wire signed [ZW-1:0] z_op = (OUT_REG != 0) ? z_r : z;
    wire [OW-1:0] rq_y;
    wire rq_ovf;
    fx_resize #(
        .IN_SIGNED(1), .IN_INT(ZW - 1 - Z_FRAC), .IN_FRAC(Z_FRAC),
        .OUT_SIGNED(OUT_SIGNED), .OUT_INT(OUT_INT), .OUT_FRAC(OUT_FRAC), .RND(RND), .OVF(OVF)
    ) u_rq (.x(z_op), .y(rq_y), .ovf(rq_ovf));
    wire [OW-1:0] out_max = {{OUT_SIGNED{1'b0}}, {(OW - OUT_SIGNED){1'b1}}};
    // NARROW (an unsigned x, so y >= 0 and z = y 2^s, s = AW - L; OUT_REG; round half up; sat or
    // checked): fx_resize(z) is q = z >> RS, plus the half bit z[RS - 1], clamped at 2^M - 1. Its
    // overflow q >= 2^M is bit_length(y) + s > RS + M (computed from y's bit length with z, in
    // S_Z), so only z's window [RS - 1, RS + M - 1] is needed: the shift's other output bits and
    // the reductions over z's high bits go. Same result and flag bit for bit.
    localparam integer RQ_RS = Z_FRAC - OUT_FRAC;
    localparam integer RQ_M = OUT_INT + OUT_FRAC;
    localparam integer NAR = (NARROW != 0 && X_SIGNED == 0 && OUT_REG != 0 && RND == 0 && OVF != 2
                              && RQ_RS >= 1 && RQ_RS + RQ_M <= ZW) ? 1 : 0;
    reg [LW-1:0] ylen;
    integer k2;
    always @* begin
        ylen = {LW{1'b0}};
        for (k2 = 0; k2 < YW; k2 = k2 + 1)
            if (y_r[k2]) ylen = k2[LW-1:0] + 1'b1;
    end
    localparam integer RQ_LIM_I = RQ_RS + RQ_M;
    localparam [LW-1:0] RQ_LIM = RQ_LIM_I[LW-1:0];
    reg big_r;
    wire [OW-1:0] ny_y;
    wire ny_ovf;
    generate
        if (NAR != 0) begin : g_nar
            wire [RQ_M:0] zw = z_r[RQ_RS + RQ_M - 1:RQ_RS - 1];
            wire [RQ_M:0] vq = {1'b0, zw[RQ_M:1]} + {{RQ_M{1'b0}}, zw[0]};
            assign ny_ovf = big_r | vq[RQ_M];
            assign ny_y = ny_ovf ? out_max : {{OUT_SIGNED{1'b0}}, vq[RQ_M-1:0]};
        end else begin : g_full
            assign ny_y = rq_y;
            assign ny_ovf = rq_ovf;
        end
    endgenerate

    always @(posedge clk) begin
        done <= 1'b0;
        if (rst) begin
            state <= S_IDLE;
            y <= {OW{1'b0}};
            ovf <= 1'b0;
            div_zero <= 1'b0;
        end else begin
            case (state)
                S_IDLE: if (start) begin
                    x_r <= x;
                    if (PIPE != 0) begin
                        a_r <= a_in;
                        if (LEN_REG == 0) len_r <= len;
                    end
                    state <= (LEN_REG != 0) ? S_LEN : S_NORM;
                end
                S_LEN: begin
                    len_r <= len;
                    state <= S_NORM;
                end
                S_NORM: begin
                    m_r <= m;
                    if (PIPE == 0) len_r <= len;
                    neg_r <= neg_x;
                    zero_r <= (a == {AW{1'b0}});
                    state <= S_SEED;
                end
                S_SEED: begin
                    if (PIPE == 0) y_r <= $signed({{(YW - 32){1'b0}}, seed[m_r[29:30-S]]});
                    it <= 4'd0;
                    state <= (PIPE != 0) ? S_LOAD : ((ITER > 0) ? S_MUL1 : S_END);
                end
                S_LOAD: begin  // PIPE: seed_q holds the seed word
                    y_r <= $signed({{(YW - 32){1'b0}}, seed_q});
                    op_a <= $signed({{(YW - 31){1'b0}}, m_r});
                    op_b <= $signed({{(YW - 32){1'b0}}, seed_q});
                    state <= (ITER > 0) ? S_MUL1 : S_END;
                end
                S_MUL1: begin
                    if (PIPE == 0) p_r <= mul_a * mul_b;
                    state <= (PIPE != 0) ? S_ACC1 : S_E;
                end
                S_ACC1: begin
                    p_r <= pp_sum;
                    state <= S_E;
                end
                S_E: begin
                    e_r <= e_nx;
                    op_a <= y_r;
                    op_b <= e_nx;
                    state <= S_MUL2;
                end
                S_MUL2: begin
                    if (PIPE == 0) p_r <= mul_a * mul_b;
                    state <= (PIPE != 0) ? S_ACC2 : S_Y;
                end
                S_ACC2: begin
                    p_r <= pp_sum;
                    state <= S_Y;
                end
                S_Y: begin
                    y_r <= y_nx;
                    op_a <= $signed({{(YW - 31){1'b0}}, m_r});
                    op_b <= y_nx;
                    it <= it + 1'b1;
                    state <= (it == ITER_LAST) ? S_END : S_MUL1;
                end
                S_Z: begin
                    z_r <= z;
                    big_r <= (ylen != {LW{1'b0}}) && (ylen + (AW_L - len_r) > RQ_LIM);
                    state <= S_OUT;
                end
                S_OUT: begin
                    y <= zero_r ? out_max : ny_y;
                    ovf <= zero_r ? 1'b0 : ny_ovf;
                    div_zero <= zero_r;
                    done <= 1'b1;
                    state <= S_IDLE;
                end
                default: state <= S_IDLE;
            endcase
        end
    end
endmodule
`default_nettype wire
