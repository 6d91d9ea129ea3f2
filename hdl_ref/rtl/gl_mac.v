// gl_mac: twin of firmware_model.fixed.lut.gl_mac, the Grunwald-Letnikov multiply-accumulate
//   acc = sum_{j<L} w[wsel][j] hist[bank][(pos - j) mod H]      (ACC_BITS signed, wrapping)
//   y   = requant(acc, e.frac + w.frac - out.frac)                (fx_resize)
// built from two parts that afsmc_top also uses (gl_mac_pair: one history, two weight sets):
//   gl_ring : the history (NBANK banks of H samples in block RAM, bank b at {b, index}), the ring
//             position and the MAC sequencer (which sample and weight index is read each cycle);
//   gl_lane : one weight ROM, the e x w product, the accumulator and the requantisation.
// The model's proof (build_gl_mac: sum |w| max|e| < 2^47) is what makes the wrapping accumulator
// equal to the model's checked int64 sum, in any order of the terms (every partial sum is a sum
// of a subset of the terms, so it is in range too); that is what lets `pre` below reorder them.
// Commands (accepted when idle, one at a time):
//   push    : hist[bank][pos] <= e_in                       (1 cycle)
//   start   : MAC of bank/wsel with the newest sample at pos; done pulses CYCLES = L + 3 + RD_REG
//             cycles after start, y held until the next start
//   advance : pos <= (pos + 1) mod H, once per sample after all banks (the model's ring_push)
// gl_mac_pair also has the split MAC afsmc_top uses (L >= 2):
//   pre     : start the MAC over the older samples j = 1 .. L-1 (they exist before this sample's
//             e does); then wait for
//   fin     : (while a pre-MAC lacks its sample, so also while busy) hist[pos] <= e_in, and the
//             j = 0 term (read back from the ring) is the last one accumulated: done pulses
//             RD_REG + 4 cycles after fin if the older samples are done by then, else
//             RD_REG + 4 cycles after they are.
// RD_REG = 1 puts a register between the memory reads and the product (the block RAM -> product
// path was the critical one of afsmc_top), one cycle more per MAC.
`default_nettype none
module gl_ring #(
    parameter integer EW = 18,          // error sample bits (two's complement)
    parameter integer L = 256,          // memory length (weights per set)
    parameter integer H = 256,          // ring length, H >= L
    parameter integer BANK_BITS = 0,    // NBANK = 2^BANK_BITS history banks
    parameter integer RD_REG = 0
) (
    input  wire                                      clk,
    input  wire                                      rst,
    input  wire                                      push,
    input  wire                                      start,
    input  wire                                      pre,
    input  wire                                      fin,
    input  wire                                      advance,
    input  wire [((BANK_BITS > 0) ? BANK_BITS : 1)-1:0] bank,
    input  wire [EW-1:0]                             e_in,
    output wire [((L > 1) ? $clog2(L) : 1)-1:0]      rd_j,     // weight index read this cycle
    output wire [EW-1:0]                             e_op,     // sample operand of the product
    output wire                                      acc_clr,  // a MAC starts: clear the sum
    output wire                                      acc_en,   // prod (of e_op, w_op) is valid
    output wire                                      y_load,   // acc is complete: latch y
    output reg                                       done,
    output wire                                      busy
);
    localparam integer HB = (H > 1) ? $clog2(H) : 1;
    localparam integer LB = (L > 1) ? $clog2(L) : 1;
    localparam integer CB = LB + 1;
    localparam integer AW = BANK_BITS + HB;
    localparam [31:0] H_LAST32 = H - 1;
    localparam [HB-1:0] H_LAST = H_LAST32[HB-1:0];
    // read [-> register] -> product -> accumulate -> y
    localparam [2:0] TAIL = (RD_REG != 0) ? 3'd4 : 3'd3;

    reg [EW-1:0] hist [0:(1 << AW) - 1];
    // the model's history starts at zero; so does block RAM after configuration
    integer i;
    initial for (i = 0; i < (1 << AW); i = i + 1) hist[i] = {EW{1'b0}};

    reg [HB-1:0] pos, idx;
    reg [CB-1:0] j;
    reg running, waiting, pre_r, have_e;
    reg [2:0] tail;
    reg [2 + RD_REG:1] v;   // valid bits of the read [and register] and product stages
    reg [EW-1:0] e_rd;
    wire [HB-1:0] pos_m1 = (pos == {HB{1'b0}}) ? H_LAST : pos - 1'b1;
    assign busy = running | waiting | (tail != 3'd0);
    wire idle = ~busy;
    wire go = (start | pre) & idle;
    wire fin_ok = fin & pre_r & ~have_e;
    wire wr = (push & idle) | fin_ok;
    wire last = pre_r ? (j == {CB{1'b0}}) : ({{(32 - CB){1'b0}}, j} == L - 1);
    assign rd_j = j[LB-1:0];
    assign acc_clr = go;
    assign acc_en = v[2 + RD_REG];
    assign y_load = tail == 3'd1;

    reg [((BANK_BITS > 0) ? BANK_BITS : 1)-1:0] bank_r;
    wire [AW-1:0] waddr, raddr;
    generate if (BANK_BITS > 0) begin : g_bank
        assign waddr = {fin_ok ? bank_r : bank, pos};
        assign raddr = {bank_r, idx};
    end else begin : g_nobank
        /* verilator lint_off UNUSEDSIGNAL */
        wire unused_bank = ^{bank, bank_r};
        /* verilator lint_on UNUSEDSIGNAL */
        assign waddr = pos;
        assign raddr = idx;
    end endgenerate

    // the ring memory: one write port (push / fin), one read port (MAC); block RAM
    always @(posedge clk) begin
        if (wr)
            hist[waddr] <= e_in;
        e_rd <= hist[raddr];
    end
    generate if (RD_REG != 0) begin : g_rdreg
        reg [EW-1:0] e_q;
        always @(posedge clk) e_q <= e_rd;
        assign e_op = e_q;
    end else begin : g_nordreg
        assign e_op = e_rd;
    end endgenerate

    always @(posedge clk) begin
        done <= 1'b0;
        if (rst) begin
            pos <= {HB{1'b0}};
            running <= 1'b0;
            waiting <= 1'b0;
            pre_r <= 1'b0;
            have_e <= 1'b0;
            tail <= 3'd0;
            v <= 0;
        end else begin
            v <= {v[1 + RD_REG:1], running};
            if (fin_ok)
                have_e <= 1'b1;
            if (go) begin
                running <= 1'b1;
                pre_r <= pre & ~start;
                have_e <= 1'b0;
                bank_r <= bank;
                idx <= start ? pos : pos_m1;
                j <= start ? {CB{1'b0}} : {{(CB - 1){1'b0}}, 1'b1};
            end else if (running) begin
                if (last) begin
                    running <= 1'b0;
                    pre_r <= 1'b0;
                    tail <= TAIL;
                end else if (pre_r && {{(32 - CB){1'b0}}, j} == L - 1) begin
                    // the older samples are read: the newest one (j = 0) once fin has written it
                    idx <= pos;
                    j <= {CB{1'b0}};
                    if (!(have_e | fin_ok)) begin
                        running <= 1'b0;
                        waiting <= 1'b1;
                    end
                end else begin
                    idx <= (idx == {HB{1'b0}}) ? H_LAST : idx - 1'b1;
                    j <= j + 1'b1;
                end
            end else if (waiting) begin
                if (fin_ok) begin   // written at this edge, read at the next
                    waiting <= 1'b0;
                    running <= 1'b1;
                end
            end else if (tail != 3'd0) begin
                tail <= tail - 1'b1;
                if (tail == 3'd1)
                    done <= 1'b1;
            end
            if (advance && idle)
                pos <= (pos == H_LAST) ? {HB{1'b0}} : pos + 1'b1;
        end
    end
endmodule

// gl_lane: one weight ROM of 2^WSEL_BITS sets of L weights (rows of 2^clog2(L) words) taken from
// rows W_ROW .. of W_FILE (which holds W_ROWS rows, 0: 2^WSEL_BITS; hdl_ref.gen and the
// exporter write it row-major), the product with the ring's sample and the accumulator.
module gl_lane #(
    parameter integer E_INT = 2,        // error samples: signed
    parameter integer E_FRAC = 15,
    parameter integer W_INT = 7,        // weights: signed
    parameter integer W_FRAC = 17,
    parameter integer OUT_SIGNED = 1,
    parameter integer OUT_INT = 9,
    parameter integer OUT_FRAC = 16,
    parameter integer ACC_BITS = 48,
    parameter integer L = 256,
    parameter integer WSEL_BITS = 0,
    parameter integer W_ROW = 0,
    parameter integer W_ROWS = 0,
    parameter integer RD_REG = 0,
    parameter integer RND = 0,
    parameter integer OVF = 0,
    parameter W_FILE = "gl_w.hex"
) (
    input  wire                                         clk,
    input  wire                                         rst,
    input  wire [((WSEL_BITS > 0) ? WSEL_BITS : 1)-1:0] wsel,
    input  wire [((L > 1) ? $clog2(L) : 1)-1:0]         rd_j,
    input  wire [E_INT + E_FRAC:0]                      e_op,
    input  wire                                         acc_clr,
    input  wire                                         acc_en,
    input  wire                                         y_load,
    output reg  [OUT_SIGNED + OUT_INT + OUT_FRAC - 1:0] y
);
    localparam integer EW = 1 + E_INT + E_FRAC;
    localparam integer WW = 1 + W_INT + W_FRAC;
    localparam integer OW = OUT_SIGNED + OUT_INT + OUT_FRAC;
    localparam integer LB = (L > 1) ? $clog2(L) : 1;
    localparam integer NW = (1 << WSEL_BITS) << LB;       // words of this lane's ROM
    localparam integer ROWS = (W_ROWS > 0) ? W_ROWS : (1 << WSEL_BITS);

    reg [WW-1:0] wrom [0:NW - 1];
    generate if (W_ROW == 0 && ROWS == (1 << WSEL_BITS)) begin : g_whole
        initial $readmemh(W_FILE, wrom);
    end else begin : g_rows
        // only this lane's sets go into its ROM: the file is read into an initial-only array
        // (registers for yosys, so the copy below is constant-folded and only wrom is a memory)
        (* mem2reg *) reg [WW-1:0] wfile [0:(ROWS << LB) - 1];
        integer k;
        initial begin
            $readmemh(W_FILE, wfile);
            for (k = 0; k < NW; k = k + 1)
                wrom[k] = wfile[(W_ROW << LB) + k];
        end
    end endgenerate

    reg [WW-1:0] w_rd;
    wire [WW-1:0] w_op;
    reg signed [EW+WW-1:0] prod;
    reg signed [ACC_BITS-1:0] acc;
    generate if (WSEL_BITS > 0) begin : g_wsel
        reg [WSEL_BITS-1:0] wsel_r;
        always @(posedge clk) begin
            if (acc_clr)
                wsel_r <= wsel;
            w_rd <= wrom[{wsel_r, rd_j}];
        end
    end else begin : g_nowsel
        /* verilator lint_off UNUSEDSIGNAL */
        wire unused_wsel = ^wsel;
        /* verilator lint_on UNUSEDSIGNAL */
        always @(posedge clk) w_rd <= wrom[rd_j];
    end endgenerate
    generate if (RD_REG != 0) begin : g_rdreg
        reg [WW-1:0] w_q;
        always @(posedge clk) w_q <= w_rd;
        assign w_op = w_q;
    end else begin : g_nordreg
        assign w_op = w_rd;
    end endgenerate

    wire [OW-1:0] rq_y;
    /* verilator lint_off UNUSEDSIGNAL */
    wire rq_ovf;   // saturation of the output is the model's FLAG_SAT: not a port here
    /* verilator lint_on UNUSEDSIGNAL */
    fx_resize #(
        .IN_SIGNED(1), .IN_INT(ACC_BITS - 1 - (E_FRAC + W_FRAC)), .IN_FRAC(E_FRAC + W_FRAC),
        .OUT_SIGNED(OUT_SIGNED), .OUT_INT(OUT_INT), .OUT_FRAC(OUT_FRAC), .RND(RND), .OVF(OVF)
    ) u_rq (.x(acc), .y(rq_y), .ovf(rq_ovf));

    always @(posedge clk) begin
        if (rst) begin
            acc <= {ACC_BITS{1'b0}};
            y <= {OW{1'b0}};
        end else begin
            prod <= $signed(e_op) * $signed(w_op);
            if (acc_clr)
                acc <= {ACC_BITS{1'b0}};
            else if (acc_en)
                acc <= acc + {{(ACC_BITS - EW - WW){prod[EW+WW-1]}}, prod};
            if (y_load)
                y <= rq_y;
        end
    end
endmodule

// gl_mac: one ring, one lane (the block the tests drive with several banks and weight sets)
module gl_mac #(
    parameter integer E_INT = 2,        // error samples: signed
    parameter integer E_FRAC = 15,
    parameter integer W_INT = 7,        // weights: signed
    parameter integer W_FRAC = 17,
    parameter integer OUT_SIGNED = 1,
    parameter integer OUT_INT = 9,
    parameter integer OUT_FRAC = 16,
    parameter integer ACC_BITS = 48,
    parameter integer L = 256,          // memory length (weights per set)
    parameter integer H = 256,          // ring length, H >= L
    parameter integer BANK_BITS = 2,    // NBANK = 2^BANK_BITS history banks (corners)
    parameter integer WSEL_BITS = 3,    // NWSET = 2^WSEL_BITS weight sets
    parameter integer RD_REG = 0,
    parameter integer RND = 0,
    parameter integer OVF = 0,
    parameter W_FILE = "gl_w.hex"
) (
    input  wire                                         clk,
    input  wire                                         rst,
    input  wire                                         push,
    input  wire                                         start,
    input  wire                                         advance,
    input  wire [BANK_BITS-1:0]                         bank,
    input  wire [WSEL_BITS-1:0]                         wsel,
    input  wire [E_INT + E_FRAC:0]                      e_in,
    output wire                                         done,
    output wire                                         busy,
    output wire [OUT_SIGNED + OUT_INT + OUT_FRAC - 1:0] y
);
    localparam integer EW = 1 + E_INT + E_FRAC;
    localparam integer LB = (L > 1) ? $clog2(L) : 1;
    wire [LB-1:0] rd_j;
    wire [EW-1:0] e_op;
    wire acc_clr, acc_en, y_load;
    gl_ring #(.EW(EW), .L(L), .H(H), .BANK_BITS(BANK_BITS), .RD_REG(RD_REG)) u_ring (
        .clk(clk), .rst(rst), .push(push), .start(start), .pre(1'b0), .fin(1'b0), .advance(advance),
        .bank(bank), .e_in(e_in), .rd_j(rd_j), .e_op(e_op), .acc_clr(acc_clr), .acc_en(acc_en),
        .y_load(y_load), .done(done), .busy(busy));
    gl_lane #(.E_INT(E_INT), .E_FRAC(E_FRAC), .W_INT(W_INT), .W_FRAC(W_FRAC), .OUT_SIGNED(OUT_SIGNED),
              .OUT_INT(OUT_INT), .OUT_FRAC(OUT_FRAC), .ACC_BITS(ACC_BITS), .L(L), .WSEL_BITS(WSEL_BITS),
              .RD_REG(RD_REG), .RND(RND), .OVF(OVF), .W_FILE(W_FILE)) u_lane (
        .clk(clk), .rst(rst), .wsel(wsel), .rd_j(rd_j), .e_op(e_op), .acc_clr(acc_clr), .acc_en(acc_en),
        .y_load(y_load), .y(y));
endmodule

// gl_mac_pair_banked: two operators over one history memory of NBANK = 2^BANK_BITS rings (force_top:
// the four corners' trim rings in one memory, D^-lambda and D^eta of each), lane A and lane B each
// with 2^WSEL_BITS weight sets (rows W_ROW .. of its file), both read in the same pass; one MAC at a
// time. Commands as gl_ring (push, start, pre, fin, advance) with the ring `bank` and weight set
// `wsel` taken at push / start / pre (fin writes the bank of its pre-MAC); done / busy for both
// lanes, ya and yb held until the next MAC.
module gl_mac_pair_banked #(
    parameter integer E_INT = 2,
    parameter integer E_FRAC = 15,
    parameter integer A_W_INT = 7,
    parameter integer A_W_FRAC = 17,
    parameter integer A_OUT_SIGNED = 1,
    parameter integer A_OUT_INT = 9,
    parameter integer A_OUT_FRAC = 16,
    parameter integer B_W_INT = 7,
    parameter integer B_W_FRAC = 17,
    parameter integer B_OUT_SIGNED = 1,
    parameter integer B_OUT_INT = 9,
    parameter integer B_OUT_FRAC = 16,
    parameter integer ACC_BITS = 48,
    parameter integer L = 256,
    parameter integer H = 256,
    parameter integer BANK_BITS = 0,
    parameter integer WSEL_BITS = 0,
    parameter integer W_ROW = 0,        // this pair's first weight set in both files
    parameter integer W_ROWS = 1,       // weight sets in each file
    parameter integer RD_REG = 0,
    parameter integer RND = 0,
    parameter integer OVF = 0,
    parameter A_W_FILE = "gl_wa.hex",
    parameter B_W_FILE = "gl_wb.hex"
) (
    input  wire                                               clk,
    input  wire                                               rst,
    input  wire                                               push,
    input  wire                                               start,
    input  wire                                               pre,
    input  wire                                               fin,
    input  wire                                               advance,
    input  wire [((BANK_BITS > 0) ? BANK_BITS : 1)-1:0]       bank,
    input  wire [((WSEL_BITS > 0) ? WSEL_BITS : 1)-1:0]       wsel,
    input  wire [E_INT + E_FRAC:0]                            e_in,
    output wire                                               done,
    output wire                                               busy,
    output wire [A_OUT_SIGNED + A_OUT_INT + A_OUT_FRAC - 1:0] ya,
    output wire [B_OUT_SIGNED + B_OUT_INT + B_OUT_FRAC - 1:0] yb
);
    localparam integer EW = 1 + E_INT + E_FRAC;
    localparam integer LB = (L > 1) ? $clog2(L) : 1;
    wire [LB-1:0] rd_j;
    wire [EW-1:0] e_op;
    wire acc_clr, acc_en, y_load;
    gl_ring #(.EW(EW), .L(L), .H(H), .BANK_BITS(BANK_BITS), .RD_REG(RD_REG)) u_ring (
        .clk(clk), .rst(rst), .push(push), .start(start), .pre(pre), .fin(fin), .advance(advance),
        .bank(bank), .e_in(e_in), .rd_j(rd_j), .e_op(e_op), .acc_clr(acc_clr), .acc_en(acc_en),
        .y_load(y_load), .done(done), .busy(busy));
    gl_lane #(.E_INT(E_INT), .E_FRAC(E_FRAC), .W_INT(A_W_INT), .W_FRAC(A_W_FRAC), .OUT_SIGNED(A_OUT_SIGNED),
              .OUT_INT(A_OUT_INT), .OUT_FRAC(A_OUT_FRAC), .ACC_BITS(ACC_BITS), .L(L), .WSEL_BITS(WSEL_BITS),
              .W_ROW(W_ROW), .W_ROWS(W_ROWS), .RD_REG(RD_REG), .RND(RND), .OVF(OVF), .W_FILE(A_W_FILE)) u_a (
        .clk(clk), .rst(rst), .wsel(wsel), .rd_j(rd_j), .e_op(e_op), .acc_clr(acc_clr), .acc_en(acc_en),
        .y_load(y_load), .y(ya));
    gl_lane #(.E_INT(E_INT), .E_FRAC(E_FRAC), .W_INT(B_W_INT), .W_FRAC(B_W_FRAC), .OUT_SIGNED(B_OUT_SIGNED),
              .OUT_INT(B_OUT_INT), .OUT_FRAC(B_OUT_FRAC), .ACC_BITS(ACC_BITS), .L(L), .WSEL_BITS(WSEL_BITS),
              .W_ROW(W_ROW), .W_ROWS(W_ROWS), .RD_REG(RD_REG), .RND(RND), .OVF(OVF), .W_FILE(B_W_FILE)) u_b (
        .clk(clk), .rst(rst), .wsel(wsel), .rd_j(rd_j), .e_op(e_op), .acc_clr(acc_clr), .acc_en(acc_en),
        .y_load(y_load), .y(yb));
endmodule

// gl_mac_pair: gl_mac_pair_banked with one ring and one weight set per lane (afsmc_top: D^-lambda
// and D^eta of a corner, both of its error e, row W_ROW of each file).
module gl_mac_pair #(
    parameter integer E_INT = 2,
    parameter integer E_FRAC = 15,
    parameter integer A_W_INT = 7,
    parameter integer A_W_FRAC = 17,
    parameter integer A_OUT_SIGNED = 1,
    parameter integer A_OUT_INT = 9,
    parameter integer A_OUT_FRAC = 16,
    parameter integer B_W_INT = 7,
    parameter integer B_W_FRAC = 17,
    parameter integer B_OUT_SIGNED = 1,
    parameter integer B_OUT_INT = 9,
    parameter integer B_OUT_FRAC = 16,
    parameter integer ACC_BITS = 48,
    parameter integer L = 256,
    parameter integer H = 256,
    parameter integer W_ROW = 0,        // this pair's weight set in both files
    parameter integer W_ROWS = 1,       // weight sets in each file
    parameter integer RD_REG = 0,
    parameter integer RND = 0,
    parameter integer OVF = 0,
    parameter A_W_FILE = "gl_wa.hex",
    parameter B_W_FILE = "gl_wb.hex"
) (
    input  wire                                               clk,
    input  wire                                               rst,
    input  wire                                               push,
    input  wire                                               start,
    input  wire                                               pre,
    input  wire                                               fin,
    input  wire                                               advance,
    input  wire [E_INT + E_FRAC:0]                            e_in,
    output wire                                               done,
    output wire                                               busy,
    output wire [A_OUT_SIGNED + A_OUT_INT + A_OUT_FRAC - 1:0] ya,
    output wire [B_OUT_SIGNED + B_OUT_INT + B_OUT_FRAC - 1:0] yb
);
    gl_mac_pair_banked #(.E_INT(E_INT), .E_FRAC(E_FRAC), .A_W_INT(A_W_INT), .A_W_FRAC(A_W_FRAC),
        .A_OUT_SIGNED(A_OUT_SIGNED), .A_OUT_INT(A_OUT_INT), .A_OUT_FRAC(A_OUT_FRAC), .B_W_INT(B_W_INT),
        .B_W_FRAC(B_W_FRAC), .B_OUT_SIGNED(B_OUT_SIGNED), .B_OUT_INT(B_OUT_INT), .B_OUT_FRAC(B_OUT_FRAC),
        .ACC_BITS(ACC_BITS), .L(L), .H(H), .BANK_BITS(0), .WSEL_BITS(0), .W_ROW(W_ROW), .W_ROWS(W_ROWS),
        .RD_REG(RD_REG), .RND(RND), .OVF(OVF), .A_W_FILE(A_W_FILE), .B_W_FILE(B_W_FILE)) u_pair (
        .clk(clk), .rst(rst), .push(push), .start(start), .pre(pre), .fin(fin), .advance(advance),
        .bank(1'b0), .wsel(1'b0), .e_in(e_in), .done(done), .busy(busy), .ya(ya), .yb(yb));
endmodule
`default_nettype wire
