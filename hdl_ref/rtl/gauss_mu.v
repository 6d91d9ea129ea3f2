// gauss_mu: twin of firmware_model.fixed.lut.gauss_mu, mu = exp(-((x - c) / w)^2) from the table
// T[i] = Q(exp(-(i h)^2)), i = 0..N, with linear interpolation:
//   dr = |x - c| * inv_w (exact);  i = dr >> SHIFT;  t = dr mod 2^SHIFT
//   mu = i >= N ? 0 : T[i] + floor(((T[i+1] - T[i]) t + 2^(SHIFT-1)) / 2^SHIFT)
// The table is the one lut.build_gauss_lut builds, loaded with $readmemh from TABLE_FILE
// (hdl_ref.gen writes it). Two read ports of one ROM (block RAM): T[i] and T[i+1] arrive
// together. Pipelined: a new input every cycle, out_valid 2 + PIPE + PIPE_IN + PIPE_RD + PIPE_AD cycles
// after in_valid
// (PIPE = 1 puts a register after the interpolation product: the block-RAM -> multiply -> add path
// was the critical path of afsmc_top, 52 MHz; PIPE_IN = 1 one after |x - c| * inv_w: the
// subtract -> multiply -> index -> table address path was the next one, 57.9 MHz; PIPE_RD = 1 one
// on the table outputs: the block RAM's 5.8 ns clock-to-out -> T1 - T0 -> product was next, 58.4).
// Inputs outside their formats cannot occur (the port widths are the formats), so the model's
// operand clamping has no hardware counterpart.
`default_nettype none
module gauss_mu #(
    parameter integer X_SIGNED = 1,
    parameter integer X_INT = 1,
    parameter integer X_FRAC = 14,
    parameter integer W_INT = 3,       // inv_w = 1/w is unsigned
    parameter integer W_FRAC = 0,
    parameter integer OUT_SIGNED = 0,
    parameter integer OUT_INT = 1,
    parameter integer OUT_FRAC = 16,
    parameter integer SHIFT = 6,       // GaussLut.shift = x.frac + w.frac + log2_step
    parameter integer N_LOG2 = 10,     // N = 2^N_LOG2 = d_max / h; the table has N + 1 entries
    parameter integer PIPE = 0,        // 1: register the interpolation product (latency + 1)
    parameter integer PIPE_IN = 0,     // 1: register dr = |x - c| inv_w (latency + 1)
    parameter integer PIPE_RD = 0,     // 1: register the table outputs T0, T1 (latency + 1)
    parameter integer PIPE_AD = 0,     // 1: register |x - c| before the product (latency + 1)
    parameter TABLE_FILE = "gauss.hex"
) (
    input  wire                                         clk,
    input  wire                                         rst,       // clears the valid pipeline
    input  wire                                         in_valid,
    input  wire [X_SIGNED + X_INT + X_FRAC - 1:0]       x,
    input  wire [X_SIGNED + X_INT + X_FRAC - 1:0]       c,
    input  wire [W_INT + W_FRAC - 1:0]                  inv_w,
    output reg                                          out_valid,
    output reg  [OUT_SIGNED + OUT_INT + OUT_FRAC - 1:0] mu
);
    localparam integer XW = X_SIGNED + X_INT + X_FRAC;
    localparam integer WW = W_INT + W_FRAC;
    localparam integer OW = OUT_SIGNED + OUT_INT + OUT_FRAC;
    localparam [31:0] N = 1 << N_LOG2;
    localparam integer DW = XW + 1;            // |x - c| <= 2^(XW) - 1 as unsigned
    localparam integer RW = DW + WW;           // dr
    localparam integer IW = (RW - SHIFT > N_LOG2 + 1) ? RW - SHIFT : N_LOG2 + 1;
    localparam integer SW = (SHIFT > 0) ? SHIFT : 1;

    // stage 0: exact distance, table index and interpolation fraction
    wire signed [XW:0] xe = (X_SIGNED != 0) ? $signed({x[XW-1], x}) : $signed({1'b0, x});
    wire signed [XW:0] ce = (X_SIGNED != 0) ? $signed({c[XW-1], c}) : $signed({1'b0, c});
    wire signed [XW+1:0] dx = xe - ce;
    /* verilator lint_off UNUSEDSIGNAL */
    wire signed [XW+1:0] ndx = -dx;             // only its low DW bits: |dx| < 2^DW
    wire [DW-1:0] adx0 = dx[XW+1] ? ndx[DW-1:0] : dx[DW-1:0];
    // optional stage 0a (PIPE_AD = 1): |x - c| one cycle later (force_top: x - c -> abs -> product
    // -> dr in one cycle was a path of 13-16 ns)
    reg [DW-1:0] adx_p;
    reg [WW-1:0] inv_w_p;
    reg valid_ad_p;
    always @(posedge clk) begin
        adx_p <= adx0;
        inv_w_p <= inv_w;
        valid_ad_p <= in_valid & ~rst;
    end
    wire [DW-1:0] adx = (PIPE_AD != 0) ? adx_p : adx0;
    wire [WW-1:0] inv_w_s = (PIPE_AD != 0) ? inv_w_p : inv_w;
    wire valid_ad = (PIPE_AD != 0) ? valid_ad_p : in_valid;
    wire [RW-1:0] dr0 = adx * inv_w_s;
    // optional stage 0b (PIPE_IN = 1): the product one cycle later
    reg [RW-1:0] dr_p;
    reg valid_in_p;
    always @(posedge clk) begin
        dr_p <= dr0;
        valid_in_p <= valid_ad & ~rst;
    end
    wire [RW-1:0] dr = (PIPE_IN != 0) ? dr_p : dr0;
    wire valid0 = (PIPE_IN != 0) ? valid_in_p : valid_ad;
    wire [IW-1:0] idx = {{(IW - (RW - SHIFT)){1'b0}}, dr[RW-1:SHIFT]};
    wire beyond = idx >= N[IW-1:0];
    wire [N_LOG2:0] a0 = beyond ? {(N_LOG2 + 1){1'b0}} : idx[N_LOG2:0];
    wire [N_LOG2:0] a1 = a0 + 1'b1;
    wire [SW-1:0] frac;
    generate
        if (SHIFT > 0) begin : g_frac
            assign frac = dr[SW-1:0];
        end else begin : g_nofrac
            assign frac = 1'b0;
        end
    endgenerate

    reg [OW-1:0] rom [0:N];
    initial $readmemh(TABLE_FILE, rom);

    // stage 1: table read (synchronous, block RAM)
    reg [OW-1:0] t0, t1;
    reg [SW-1:0] frac1;
    reg beyond1, valid1;
    always @(posedge clk) begin
        t0 <= rom[a0];
        t1 <= rom[a1];
        frac1 <= frac;
        beyond1 <= beyond;
        valid1 <= valid0 & ~rst;
    end

    // optional stage 1b (PIPE_RD = 1): the table words and the flags one cycle later
    reg [OW-1:0] t0_q, t1_q;
    reg [SW-1:0] frac_q;
    reg beyond_q, valid_q;
    always @(posedge clk) begin
        t0_q <= t0;
        t1_q <= t1;
        frac_q <= frac1;
        beyond_q <= beyond1;
        valid_q <= valid1 & ~rst;
    end
    wire [OW-1:0] t0_r = (PIPE_RD != 0) ? t0_q : t0;
    wire [OW-1:0] t1_r = (PIPE_RD != 0) ? t1_q : t1;
    wire [SW-1:0] frac_r = (PIPE_RD != 0) ? frac_q : frac1;
    wire beyond_r = (PIPE_RD != 0) ? beyond_q : beyond1;
    wire valid_r = (PIPE_RD != 0) ? valid_q : valid1;

    // stage 2: interpolation (T1 - T0 <= 0 for exp(-d^2), kept signed for any table)
    wire signed [OW:0] dt = $signed({1'b0, t1_r}) - $signed({1'b0, t0_r});
    wire signed [OW+SW+1:0] prod1 = dt * $signed({1'b0, frac_r});
    // optional stage 2b (PIPE = 1): the product, T0 and the flags one cycle later
    reg signed [OW+SW+1:0] prod_p;
    reg [OW-1:0] t0_p;
    reg beyond_p, valid_p;
    always @(posedge clk) begin
        prod_p <= prod1;
        t0_p <= t0_r;
        beyond_p <= beyond_r;
        valid_p <= valid_r & ~rst;
    end
    wire signed [OW+SW+1:0] prod = (PIPE != 0) ? prod_p : prod1;
    wire [OW-1:0] t0_s = (PIPE != 0) ? t0_p : t0_r;
    wire beyond_s = (PIPE != 0) ? beyond_p : beyond_r;
    wire valid_s = (PIPE != 0) ? valid_p : valid_r;
    wire signed [OW+SW+1:0] rnd = prod + ((SHIFT > 0) ? (1 << (SW - 1)) : 0);
    wire signed [OW+SW+1:0] step = rnd >>> SHIFT;
    wire [OW-1:0] interp = t0_s + step[OW-1:0];   // in [T1, T0]: the high bits are sign copies
    /* verilator lint_on UNUSEDSIGNAL */
    always @(posedge clk) begin
        out_valid <= valid_s & ~rst;
        mu <= beyond_s ? {OW{1'b0}} : ((SHIFT > 0) ? interp : t0_s);
    end
endmodule
`default_nettype wire
