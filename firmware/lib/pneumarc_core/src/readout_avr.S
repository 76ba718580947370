/* AVR only: on any other target this file assembles to nothing (the portable C is used). */
#if defined(__AVR__)

; AVR multiply-accumulate kernel of the readout (weights format v2, shared/readout_format.md).
;
;   int64_t pneumarcReadoutDotAvr(const int16_t* weights,    // r25:r24
;                                 const int16_t* samples,    // r23:r22
;                                 uint8_t rows,              // r20
;                                 uint8_t lags,              // r18
;                                 uint8_t rowStride);        // r16
;
; Returns the exact sum_{r<rows} sum_{k<lags} weights[r*lags + k] * samples[r*rowStride + k]
; in r25..r18, bit-identical to readoutDotPortable() in readout.cpp. Preconditions (checked by
; the callers): rows * lags <= 511 and 0 <= rowStride - lags <= 127. The weights are in program
; memory and are read with `lpm`, so they must lie in the first 64 KB of flash (avr-gcc puts
; progmem data right after the vectors; verifyDefaultReadoutModel() at start-up and
; tests/simavr/stack_check.sh on both boards' images check it); the samples are in RAM.
;
; How it stays exact without sign-extending every product:
;  * Each 16x16 signed product p (|p| <= 2^30) is formed in 32 bits with muls/mul/mulsu
;    (Atmel AVR201) and its sign bit is flipped, which adds 2^31: p + 2^31 is in [0, 2^32).
;  * These are summed unsigned into a 40-bit accumulator, i.e. modulo 2^40, after starting it
;    at -n * 2^31 (n = rows * lags). At the end it holds sum(p) modulo 2^40.
;  * |sum(p)| <= 511 * (2^30 - 2^15) < 2^39, so sign-extending bit 39 recovers the exact value.
;
; Cycles: 33 per term (6 for the two `lpm`, 4 for the two `ld`, 18 for the multiply, 5 for the
; accumulate) plus about 7 per row and 70 per call; see tools/simavr/bench.sh for the measured
; figures.
;
; ABI (avr-gcc): r0, r18-r27, r30, r31 are call-clobbered; r2-r17, r28, r29 are saved here when
; used; r1 is cleared before returning (mul writes it).


#define wl r20
#define wh r21
#define dl r22
#define dh r23
#define p0 r24
#define p1 r25
#define p2 r18
#define p3 r19
#define a0 r8
#define a1 r9
#define a2 r10
#define a3 r11
#define a4 r12
#define zero r13
#define rows r14
#define count r15
#define rem r16
#define quads r17
#define skip r7

; acc += weights[j] * samples[j], advancing Z (weights, flash) and X (samples, RAM) by one int16.
.macro TERM
        lpm     wl, Z+
        lpm     wh, Z+
        ld      dl, X+
        ld      dh, X+
        muls    wh, dh          ; r1:r0 = wh * dh (signed x signed)
        movw    p2, r0          ; p3:p2 = high partial
        mul     wl, dl          ; r1:r0 = wl * dl (unsigned x unsigned)
        movw    p0, r0          ; p1:p0 = low partial
        mulsu   wh, dl          ; r1:r0 = wh * dl (signed x unsigned), C = sign of the partial
        sbci    p3, 0x80        ; sign-extends the partial into p3 (-C) and flips bit 31 (+2^31)
        add     p1, r0
        adc     p2, r1
        adc     p3, zero
        mulsu   dh, wl          ; r1:r0 = dh * wl (signed x unsigned), C = sign of the partial
        sbc     p3, zero
        add     p1, r0
        adc     p2, r1
        adc     p3, zero        ; p3:p0 = p + 2^31 (mod 2^32)
        add     a0, p0
        adc     a1, p1
        adc     a2, p2
        adc     a3, p3
        adc     a4, zero
.endm

        .section .text.pneumarcReadoutDotAvr, "ax", @progbits
        .global pneumarcReadoutDotAvr
        .type   pneumarcReadoutDotAvr, @function
pneumarcReadoutDotAvr:
        push    r7
        push    r8
        push    r9
        push    r10
        push    r11
        push    r12
        push    r13
        push    r14
        push    r15
        push    r16
        push    r17
        movw    r30, r24        ; Z = weights (flash)
        movw    r26, r22        ; X = samples
        clr     zero
        clr     a0
        clr     a1
        clr     a2
        clr     a3
        clr     a4
        tst     r20
        breq    .Lempty         ; no rows: the sum is 0
        tst     r18
        brne    .Lsetup
.Lempty:                        ; no lags: the sum is 0 (.Ldone is out of reach of a branch)
        rjmp    .Ldone
.Lsetup:
        mov     rows, r20
        mov     skip, r16       ; bytes from the end of one row window to the next window
        sub     skip, r18
        lsl     skip
        mov     rem, r18        ; lags % 4 single terms, then lags / 4 groups of four
        andi    rem, 3
        mov     quads, r18
        lsr     quads
        lsr     quads
        ; acc = -n * 2^31 (mod 2^40), n = rows * lags <= 511: bytes a4:a3 = -(n << 7).
        mul     r20, r18        ; r1:r0 = n
        lsr     r1
        ror     r0              ; r0 = n >> 1, C = n & 1
        clr     p0
        ror     p0              ; p0 = (n & 1) << 7
        sub     a3, p0
        sbc     a4, r0
.Lrow:
        mov     count, rem
        tst     count
        breq    .Lquads
.Lsingle:
        TERM
        dec     count
        brne    .Lsingle
.Lquads:                        ; four terms are 92 words: branches (+-64 words) need rjmp
        mov     count, quads
        tst     count
        brne    .Lquad
        rjmp    .Lrow_end
.Lquad:
        TERM
        TERM
        TERM
        TERM
        dec     count
        breq    .Lrow_end
        rjmp    .Lquad
.Lrow_end:
        add     r26, skip       ; X = window of the next row
        adc     r27, zero
        dec     rows
        breq    .Ldone
        rjmp    .Lrow
.Ldone:
        movw    r18, a0         ; return value r25..r18 = sign-extended a4..a0
        movw    r20, a2
        mov     r22, a4
        mov     r23, a4
        lsl     r23             ; C = bit 39
        sbc     r23, r23        ; 0x00 or 0xFF
        mov     r24, r23
        mov     r25, r23
        clr     r1
        pop     r17
        pop     r16
        pop     r15
        pop     r14
        pop     r13
        pop     r12
        pop     r11
        pop     r10
        pop     r9
        pop     r8
        pop     r7
        ret
        .size   pneumarcReadoutDotAvr, . - pneumarcReadoutDotAvr

; int64_t pneumarcRoundShiftAvr(int64_t y /* r25..r18 */, uint8_t shift /* r16 */);
;
; floor((y + 2^(shift-1)) / 2^shift) for shift 1..63 and |y| < 2^62, y for shift 0; bit-identical to
; readoutRoundShiftPortable() in readout.cpp. Computed as ((y >> (shift - 1)) + 1) >> 1, which
; cannot overflow, with whole-byte moves before the bit shifts (libgcc shifts one bit at a time).

        .section .text.pneumarcRoundShiftAvr, "ax", @progbits
        .global pneumarcRoundShiftAvr
        .type   pneumarcRoundShiftAvr, @function
pneumarcRoundShiftAvr:
        tst     r16
        breq    .Lrs_done       ; shift 0: no rounding
        mov     r26, r16        ; r26 = t = shift - 1 (r16 is call-saved: leave it alone)
        dec     r26
        mov     r27, r25        ; r27 = sign byte of y, 0x00 or 0xFF
        lsl     r27
        sbc     r27, r27
.Lrs_bytes:
        cpi     r26, 8
        brlo    .Lrs_bits
        mov     r18, r19        ; y >>= 8
        mov     r19, r20
        mov     r20, r21
        mov     r21, r22
        mov     r22, r23
        mov     r23, r24
        mov     r24, r25
        mov     r25, r27
        subi    r26, 8
        rjmp    .Lrs_bytes
.Lrs_bits:
        tst     r26
        breq    .Lrs_round
.Lrs_bit:
        asr     r25             ; y >>= 1 (arithmetic)
        ror     r24
        ror     r23
        ror     r22
        ror     r21
        ror     r20
        ror     r19
        ror     r18
        dec     r26
        brne    .Lrs_bit
.Lrs_round:
        subi    r18, 0xFF       ; y += 1 (subtracting -1 byte by byte)
        sbci    r19, 0xFF
        sbci    r20, 0xFF
        sbci    r21, 0xFF
        sbci    r22, 0xFF
        sbci    r23, 0xFF
        sbci    r24, 0xFF
        sbci    r25, 0xFF
        asr     r25             ; y >>= 1
        ror     r24
        ror     r23
        ror     r22
        ror     r21
        ror     r20
        ror     r19
        ror     r18
.Lrs_done:
        ret
        .size   pneumarcRoundShiftAvr, . - pneumarcRoundShiftAvr

#endif  // defined(__AVR__)
